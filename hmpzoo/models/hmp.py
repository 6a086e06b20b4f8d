"""The hybrid motion prior (HMP) student of phase 2 and its deployment interface.

Shapes: p (N, 93) proprioception, hist (N, H, 93) past p's oldest first,
m (N, 64) motion command, eta (N, 128), latents (N, d = 128), actions (N, 29),
indices (N, M) code indices.

Training (`forward_train`):
    eta = H(hist);  z_ref = E(p, eta, m);  z_prop = P(p, eta);  y = z_ref - sg(z_prop)
    y_hat = RVQ(y);  z_hat = sg(z_prop) + y_hat;  a_hat = D(p, eta, z_hat)
Deployment (`act`):  a = D(p, eta, P(p, eta) + sum_{m <= depth} e^(m)_{k^(m)})
Ablations (paper Sec. V-A): "no_residual" (y_hat = 0: D sees z_prop only) and
"no_prop" (z_prop = 0: D sees y_hat only).

p and hist share one running normaliser, m has its own (`normalize: true`); they
are updated by every `forward_train` in training mode and saved with the model, so
the deployed model normalises exactly as it was trained.

Checkpoint: config.json = {"model_type": "hmp", "format_version": 1, "spec": HMPSpec};
model.safetensors keys (stable; `STATE_KEY_PREFIXES`):
    history.conv.{2i}.weight|bias, history.head.1.weight|bias     student history encoder
    ref_encoder.{2i}.weight|bias                                  E (training and fidelity eval)
    prop_encoder.{2i}.weight|bias                                 P
    decoder.hidden.{i}.weight|bias, decoder.out.weight|bias       D
    rvq.embed (M, K, d), rvq.embed_sum (M, K, d), rvq.cluster_size (M, K), rvq.initialised (M,)
    obs_norm.mean|var|count, motion_norm.mean|var|count           normalisers (present always)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any, Literal

import torch
from pydantic import ValidationError
from torch import Tensor, nn

from hmpzoo.models.config import HMPSpec
from hmpzoo.models.decoder import InjectedDecoder
from hmpzoo.models.history import HistoryEncoder, mlp
from hmpzoo.models.normalizer import RunningNorm
from hmpzoo.models.rvq import ResidualVQ, RVQOutput
from hmpzoo.zoo import checkpoint

MODEL_TYPE = "hmp"
FORMAT_VERSION = 1
STATE_KEY_PREFIXES = (
    "history.",
    "ref_encoder.",
    "prop_encoder.",
    "decoder.",
    "rvq.",
    "obs_norm.",
    "motion_norm.",
)
Ablation = Literal["none", "no_residual", "no_prop"]


@dataclass
class HMPTrainOutput:
    """Everything the distillation loss and the logs need from one student forward."""

    action: Tensor  # (N, A) a_hat
    z_ref: Tensor  # (N, d)
    z_prop: Tensor  # (N, d), with gradient to P (used by L_m and L_r)
    y: Tensor  # (N, d) z_ref - sg(z_prop)
    yhat: Tensor  # (N, d)
    zhat: Tensor  # (N, d) sg(z_prop) + y_hat (or its ablation)
    eta: Tensor  # (N, 128)
    rvq: RVQOutput


class HMP(nn.Module):
    """Student of phase 2: history encoder, E, P, RVQ and the observation-injected decoder D."""

    model_type = MODEL_TYPE

    def __init__(self, spec: HMPSpec | None = None) -> None:
        super().__init__()
        spec = HMPSpec() if spec is None else spec
        self.spec = spec
        self.frozen = False
        dp, dm, d = spec.obs_dim, spec.motion_dim, spec.latent_dim
        de = spec.history.out_dim
        self.history = HistoryEncoder(dp, spec.history)
        self.ref_encoder = mlp(dp + de + dm, spec.ref_hidden, d)
        self.prop_encoder = mlp(dp + de, spec.prop_hidden, d)
        self.decoder = InjectedDecoder(d, dp + de, spec.decoder_hidden, spec.action_dim)
        self.rvq = ResidualVQ(spec.rvq)
        self.obs_norm = RunningNorm(dp, spec.norm_eps)
        self.motion_norm = RunningNorm(dm, spec.norm_eps)

    # ------------------------------------------------------------------ pieces

    def _norm_p(self, p: Tensor) -> Tensor:
        return self.obs_norm(p) if self.spec.normalize else p

    def _cond(self, p: Tensor, hist: Tensor | None, eta: Tensor | None) -> tuple[Tensor, Tensor]:
        """([p_n, eta] (N, dp + de), eta) from raw p (N, dp) and hist (N, H, dp) or a given eta."""
        self._check(p, "p", (self.spec.obs_dim,))
        if eta is None:
            if hist is None:
                raise ValueError("give hist (N, H, obs_dim) or eta")
            eta = self.encode_history(hist)
        return torch.cat((self._norm_p(p), eta), -1), eta

    def encode_history(self, hist: Tensor) -> Tensor:
        """hist: (N, H, dp) raw, oldest first -> eta (N, de). What task policies also read."""
        self._check(hist, "hist", (self.spec.history.length, self.spec.obs_dim))
        return self.history(self._norm_p(hist))

    @staticmethod
    def _check(x: Tensor, name: str, tail: tuple[int, ...]) -> None:
        if x.ndim != len(tail) + 1 or tuple(x.shape[1:]) != tail:
            raise ValueError(f"{name} must be (N, {', '.join(map(str, tail))}), got {tuple(x.shape)}")

    @staticmethod
    def _latent(z_prop: Tensor, yhat: Tensor, ablation: Ablation) -> Tensor:
        if ablation == "none":
            return z_prop + yhat
        if ablation == "no_residual":
            return z_prop
        if ablation == "no_prop":
            return yhat
        raise ValueError(f"unknown ablation {ablation!r} (none | no_residual | no_prop)")

    # ------------------------------------------------------------------ training

    def forward_train(
        self, p: Tensor, hist: Tensor, m: Tensor, depth: int | None = None, ablation: Ablation = "none"
    ) -> HMPTrainOutput:
        """p (N, dp), hist (N, H, dp), m (N, dm) -> HMPTrainOutput.

        In training mode: normalisers and codebooks update, quantizer dropout samples
        the depth unless `depth` is given. In eval mode (fidelity and codebook
        protocols) nothing updates and depth defaults to M.
        """
        self._check(m, "m", (self.spec.motion_dim,))
        if self.training and self.spec.normalize:
            self.obs_norm.update(p)
            self.motion_norm.update(m)
        cond, eta = self._cond(p, hist, None)
        mn = self.motion_norm(m) if self.spec.normalize else m
        z_ref = self.ref_encoder(torch.cat((cond, mn), -1))
        z_prop = self.prop_encoder(cond)
        sg_prop = z_prop.detach()
        y = z_ref - sg_prop
        q = self.rvq(y, depth)
        zhat = self._latent(sg_prop, q.yhat, ablation)
        action = self.decoder(cond, zhat)
        return HMPTrainOutput(action=action, z_ref=z_ref, z_prop=z_prop, y=y, yhat=q.yhat, zhat=zhat, eta=eta, rvq=q)

    # ------------------------------------------------------------------ deployment

    def act(
        self,
        p: Tensor,
        hist: Tensor | None,
        indices: Tensor,
        depth: int | None = None,
        *,
        eta: Tensor | None = None,
        ablation: Ablation = "none",
    ) -> Tensor:
        """a = D(p, eta, P(p, eta) + lookup(indices, depth)). indices (N, M) -> actions (N, A).

        Pass `eta` (from `encode_history`) instead of hist to avoid encoding twice.
        """
        cond, _ = self._cond(p, hist, eta)
        yhat = self.rvq.lookup(indices, depth).to(cond.dtype)
        return self.decoder(cond, self._latent(self.prop_encoder(cond), yhat, ablation))

    def decode(
        self,
        p: Tensor,
        hist: Tensor | None,
        yhat: Tensor,
        *,
        eta: Tensor | None = None,
        ablation: Ablation = "none",
    ) -> Tensor:
        """a = D(p, eta, P(p, eta) + y_hat) for a continuous y_hat (N, d) -> (N, A)."""
        cond, _ = self._cond(p, hist, eta)
        self._check(yhat, "yhat", (self.spec.latent_dim,))
        return self.decoder(cond, self._latent(self.prop_encoder(cond), yhat, ablation))

    def freeze(self) -> HMP:
        """No gradients, eval mode for good (train() keeps it in eval): the phase-3 action interface."""
        self.frozen = True
        self.requires_grad_(False)
        return self.eval()

    def train(self, mode: bool = True) -> HMP:
        return super().train(mode and not self.frozen)

    # ------------------------------------------------------------------ checkpoints

    def config(self) -> dict[str, Any]:
        return {"model_type": MODEL_TYPE, "format_version": FORMAT_VERSION, "spec": self.spec.model_dump(mode="json")}

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> HMP:
        """Rebuild an (untrained) HMP from a config.json dict; raises CheckpointError or ValidationError."""
        if config.get("model_type") != MODEL_TYPE:
            raise checkpoint.CheckpointError(f"model_type is {config.get('model_type')!r}, expected {MODEL_TYPE!r}")
        if config.get("format_version") != FORMAT_VERSION:
            raise checkpoint.CheckpointError(
                f"format_version {config.get('format_version')!r} is not supported (this hmpzoo reads {FORMAT_VERSION})"
            )
        if set(config) != {"model_type", "format_version", "spec"}:
            extra = sorted(set(config) - {"model_type", "format_version", "spec"})
            raise checkpoint.CheckpointError(f"unexpected or missing config keys: {extra or ['spec']}")
        try:
            spec = HMPSpec.model_validate(config["spec"])
        except ValidationError as e:
            err = e.errors()[0]
            loc = ".".join(str(x) for x in ("spec", *err["loc"]))
            raise checkpoint.CheckpointError(f"{loc}: {err['msg']}") from None
        return cls(spec)

    def save_pretrained(self, directory: str | os.PathLike[str]) -> dict[str, str]:
        """Write config.json + model.safetensors; returns their sha256 by file name."""
        return checkpoint.save_module(directory, self, self.config())

    @classmethod
    def from_pretrained(cls, directory: str | os.PathLike[str], device: str | torch.device = "cpu") -> HMP:
        """Strict load (keys, shapes, dtypes, finite values, safetensors only); not frozen."""
        return checkpoint.load_module(cls, directory, device)
