"""The task-conditioned code policy F(p, eta, c) -> logits (M, K) of phase 3, for training and deployment.

    eta    = H(p_{t-H} .. p_{t-1})          the FROZEN HMP's history encoder (with the HMP's own normaliser)
    logits = F([p̄, eta, c̄])  (N, M, K)       p̄, c̄ normalised with running statistics (the policy's own)
    k^(m)  ~ Cat(softmax(logits^(m)))        training (``MultiCategoricalDistribution``), argmax when deployed

Only F (and its normalisers) are trained. The HMP is held outside the module tree (not a submodule): its
parameters are in no optimizer, its weights in no training state, and eta is computed under ``no_grad``, so
nothing reaches it. The code policy's env steps through ``hmpzoo.envs.hmp_action.HMPAction``.

Export (``CodePolicy.save_pretrained``), a self-contained folder:

    policy/config.json            model_type "code_policy", dims, active depth, the HMP's sha256s and source ref
    policy/model.safetensors      mlp.* and the frozen normaliser statistics
    policy/hmp/config.json        a byte-for-byte copy of the HMP checkpoint the policy was trained with
    policy/hmp/model.safetensors

An exported policy finds its HMP in its own ``hmp/`` subfolder (decided so that a policy folder, on disk, in the
zoo or on the Hub, always runs without a second download and can never be paired with another HMP): loading
checks the copy's sha256 against the config (``load_with_hmp``). ``hmp.source`` records where the copy came from.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
from rsl_rl.modules import EmpiricalNormalization
from tensordict import TensorDict
from torch import Tensor, nn

from hmpzoo.envs.hmp_action import HMPAction
from hmpzoo.models.config import CodePolicySpec
from hmpzoo.models.distributions import MASKED_INDEX
from hmpzoo.models.group_actor import GroupActor
from hmpzoo.models.history import mlp
from hmpzoo.models.hmp import HMP
from hmpzoo.utils.files import atomic_write_bytes, sha256_file
from hmpzoo.zoo import checkpoint

MODEL_TYPE, FORMAT_VERSION = "code_policy", 1
HMP_SUBFOLDER = "hmp"
DISTRIBUTION = "hmpzoo.models.distributions:MultiCategoricalDistribution"


class _Frozen:
    """Holds a module outside the owner's module tree: no parameters(), no state_dict(), no train()."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module


class CodeActor(GroupActor):
    """rsl-rl actor over groups `proprio` (N, 93), `history` (N, H, 93), `command` (N, C) -> logits (N, M, K).

    ``distribution_cfg`` must name the multi-categorical distribution with the HMP's K codes; ``output_dim``
    (rsl-rl's ``env.num_actions``) is the HMP's M stages.
    """

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        hmp_folder: str,
        hidden_dims: tuple[int, ...] | list[int] = (512, 256, 128),
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
    ) -> None:
        hmp = HMP.from_pretrained(hmp_folder, obs["proprio"].device).freeze()
        s = hmp.spec
        if output_dim != s.rvq.stages:
            raise ValueError(f"the env acts with {output_dim} code indices, the HMP has {s.rvq.stages} stages")
        if distribution_cfg is None or distribution_cfg.get("num_codes") != s.rvq.codes:
            raise ValueError(f"distribution_cfg must be a {DISTRIBUTION} with num_codes={s.rvq.codes} (the HMP's K)")
        self.p_dim, self.c_dim, self.eta_dim = obs["proprio"].shape[-1], obs["command"].shape[-1], s.history.out_dim
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden_dims, activation, False, distribution_cfg)
        self.obs_normalization = obs_normalization
        self.p_normalizer = EmpiricalNormalization(self.p_dim)
        self.c_normalizer = EmpiricalNormalization(self.c_dim)
        self._hmp = _Frozen(hmp)

    @property
    def hmp(self) -> HMP:
        """The frozen HMP whose history encoder gives eta (not part of this module's parameters or state)."""
        return self._hmp.module

    def _apply(self, fn, recurse: bool = True):  # .to(device) / .cpu() move the frozen HMP along
        super()._apply(fn, recurse)
        if "_hmp" in self.__dict__:
            self._hmp.module._apply(fn, recurse)
        return self

    def eta(self, history: Tensor) -> Tensor:
        """(N, H, 93) -> (N, de) from the frozen encoder, without gradient."""
        with torch.no_grad():
            return self.hmp.encode_history(history)

    def get_latent(self, obs: TensorDict, masks: Tensor | None = None, hidden_state=None) -> Tensor:
        """(N, 93 + de + C): normalised p_t, eta_t (frozen), normalised c_t."""
        p = self.p_normalizer(obs["proprio"])
        return torch.cat((p, self.eta(obs["history"]), self.c_normalizer(obs["command"])), -1)

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.p_normalizer.update(obs["proprio"])
            self.c_normalizer.update(obs["command"])


def actor_config(spec: CodePolicySpec, hmp_folder: Path, active_depth: int, num_codes: int) -> dict:
    """The rsl-rl actor section for a code policy."""
    return {
        "class_name": "hmpzoo.models.code_policy:CodeActor",
        "hmp_folder": str(hmp_folder),
        "hidden_dims": list(spec.hidden_dims),
        "activation": "elu",
        "obs_normalization": True,
        "distribution_cfg": {
            "class_name": DISTRIBUTION,
            "num_codes": num_codes,
            "active_depth": active_depth,
            "stored_params": spec.stored_params,
            "init_logit_scale": spec.init_logit_scale,
        },
    }


class CodePolicy(nn.Module):
    """The deployed code policy F: (p (N, 93), eta (N, de), c (N, C)) -> logits (N, M, K); argmax in ``indices``.

    Normalisation is (x - mean) / (std + 0.01), statistics frozen at export. eta comes from the HMP
    (``HMP.encode_history``), which is not part of this module: see ``load_with_hmp``.
    """

    EPS = 1e-2

    def __init__(self, hidden_dims: tuple[int, ...], dims: dict[str, int], active_depth: int) -> None:
        super().__init__()
        self.hidden_dims, self.dims = tuple(hidden_dims), dict(dims)
        m, k = dims["stages"], dims["codes"]
        if not 1 <= active_depth <= m:
            raise ValueError(f"active_depth={active_depth}: must be in 1..{m}")
        self.active_depth = active_depth
        self.mlp = mlp(dims["obs"] + dims["eta"] + dims["command"], self.hidden_dims, m * k)
        for name, dim in (("p", dims["obs"]), ("c", dims["command"])):
            self.register_buffer(f"{name}_mean", torch.zeros(dim))
            self.register_buffer(f"{name}_std", torch.ones(dim))
        self.hmp_meta: dict = {}
        self.contract: dict = {}

    def forward(self, p: Tensor, eta: Tensor, c: Tensor) -> Tensor:
        """Logits (N, M, K) of every stage (also the masked ones; ``indices`` ignores them)."""
        pn = (p - self.p_mean) / (self.p_std + self.EPS)
        cn = (c - self.c_mean) / (self.c_std + self.EPS)
        out = self.mlp(torch.cat((pn, eta, cn), -1))
        return out.unflatten(-1, (self.dims["stages"], self.dims["codes"]))

    def indices(self, p: Tensor, eta: Tensor, c: Tensor) -> Tensor:
        """Argmax code a stage, (N, M) float32; ``MASKED_INDEX`` beyond the active depth (as in training)."""
        idx = self(p, eta, c)[:, : self.active_depth].argmax(-1)
        out = torch.full((p.shape[0], self.dims["stages"]), float(MASKED_INDEX), device=p.device)
        out[:, : self.active_depth] = idx.float()
        return out

    @classmethod
    def from_actor(cls, actor: CodeActor, hmp_meta: dict, contract: dict) -> CodePolicy:
        """Copy the trained rsl-rl actor's MLP, normaliser statistics and active depth."""
        dist = actor.distribution
        dims = {"obs": actor.p_dim, "eta": actor.eta_dim, "command": actor.c_dim,
                "stages": dist.num_stages, "codes": dist.num_codes}  # fmt: skip
        hidden = tuple(m.out_features for m in actor.mlp if isinstance(m, nn.Linear))[:-1]
        policy = cls(hidden, dims, dist.active_depth).to(actor.p_normalizer._mean.device)
        linears = [m for m in actor.mlp if isinstance(m, nn.Linear)]
        with torch.no_grad():
            for dst, src in zip([m for m in policy.mlp if isinstance(m, nn.Linear)], linears, strict=True):
                dst.weight.copy_(src.weight)
                dst.bias.copy_(src.bias)
            policy.p_mean.copy_(actor.p_normalizer._mean.reshape(-1))
            policy.p_std.copy_(actor.p_normalizer._std.reshape(-1))
            policy.c_mean.copy_(actor.c_normalizer._mean.reshape(-1))
            policy.c_std.copy_(actor.c_normalizer._std.reshape(-1))
        policy.hmp_meta, policy.contract = dict(hmp_meta), dict(contract)
        return policy.eval()

    # ------------------------------------------------------------------ checkpoints

    def config(self) -> dict:
        return {
            "model_type": MODEL_TYPE,
            "format_version": FORMAT_VERSION,
            "hidden_dims": list(self.hidden_dims),
            "dims": self.dims,
            "active_depth": self.active_depth,
            "hmp": self.hmp_meta,
            "contract": self.contract,
        }

    @classmethod
    def from_config(cls, config: dict) -> CodePolicy:
        if config.get("model_type") != MODEL_TYPE or config.get("format_version") != FORMAT_VERSION:
            raise checkpoint.CheckpointError(
                f"not an hmpzoo code policy v{FORMAT_VERSION} (model_type {config.get('model_type')!r}, "
                f"format_version {config.get('format_version')!r})"
            )
        policy = cls(tuple(config["hidden_dims"]), config["dims"], int(config["active_depth"]))
        policy.hmp_meta, policy.contract = dict(config["hmp"]), dict(config.get("contract", {}))
        return policy

    def save_pretrained(self, directory: str | os.PathLike[str], hmp_folder: str | os.PathLike[str]) -> dict[str, str]:
        """Write config.json + model.safetensors, and the HMP checkpoint it needs into ``directory/hmp``.

        ``hmp_folder``'s two files are copied byte for byte (skipped when the copy is already identical);
        ``self.hmp_meta`` gets their sha256s. Returns the policy files' sha256s.
        """
        from hmpzoo.zoo.refs import checkpoint_hashes

        src, dst = Path(hmp_folder), Path(directory) / HMP_SUBFOLDER
        hashes = checkpoint_hashes(src)
        dst.mkdir(parents=True, exist_ok=True)
        for name, sha in hashes.items():
            if not (dst / name).is_file() or sha256_file(dst / name) != sha:
                atomic_write_bytes(dst / name, (src / name).read_bytes())
        self.hmp_meta = {**self.hmp_meta, "folder": HMP_SUBFOLDER, "sha256": hashes}
        return checkpoint.save_module(directory, self, self.config())

    @classmethod
    def from_pretrained(cls, directory: str | os.PathLike[str], device: str | torch.device = "cpu") -> CodePolicy:
        """The policy alone (strict load); ``load_with_hmp`` also loads and checks its HMP."""
        return checkpoint.load_module(cls, directory, device).eval()


def load_with_hmp(
    directory: str | os.PathLike[str], device: str | torch.device = "cpu"
) -> tuple[CodePolicy, HMPAction]:
    """An exported code policy and its HMP (from ``directory/hmp``, sha256-checked) as a frozen ``HMPAction``."""
    from hmpzoo.zoo.refs import checkpoint_hashes

    policy = CodePolicy.from_pretrained(directory, device)
    meta = policy.hmp_meta
    folder = Path(directory) / meta.get("folder", HMP_SUBFOLDER)
    try:
        found = checkpoint_hashes(folder)
    except ValueError as e:
        raise checkpoint.CheckpointError(f"{directory}: the code policy's HMP is missing: {e}") from None
    if found != meta.get("sha256"):
        raise checkpoint.CheckpointError(
            f"{folder}: sha256 {found.get('model.safetensors', '?')[:12]} is not the HMP this policy was trained "
            f"with ({meta.get('sha256', {}).get('model.safetensors', '?')[:12]}, from {meta.get('source', '?')})"
        )
    action = HMPAction.from_pretrained(folder, policy.active_depth, device)
    d = policy.dims
    s = action.hmp.spec
    if (s.rvq.stages, s.rvq.codes, s.history.out_dim) != (d["stages"], d["codes"], d["eta"]):
        raise checkpoint.CheckpointError(f"{folder}: the HMP's (M, K, eta) do not match the policy's {d}")
    return policy, action
