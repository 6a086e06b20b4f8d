"""Model sections of a spec: the history encoder, RVQ, HMP, expert, code-policy and joint-policy specs."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, PositiveInt, model_validator

from hmpzoo.assets import g1
from hmpzoo.specs.base import Spec

# what a code policy's rollout keeps for the KL (the modes of `hmpzoo.models.distributions`)
StoredParams = Literal["log_prob", "log_softmax_fp16", "logits_fp32"]

_NJ = g1.NUM_JOINTS


class HistoryEncoderSpec(Spec):
    length: PositiveInt = Field(10, description="H: number of past p's")
    channels: tuple[PositiveInt, ...] = (64, 64)
    kernel: PositiveInt = 3
    out_dim: PositiveInt = Field(128, description="dimension of eta")


class RVQSpec(Spec):
    stages: PositiveInt = Field(8, description="M: number of residual stages")
    codes: PositiveInt = Field(1024, description="K: codes per stage")
    dim: PositiveInt = Field(128, description="d: code dimension")
    decay: float = Field(0.99, gt=0.0, lt=1.0, description="EMA decay of the codebooks")
    estimator: Literal["rotation", "ste"] = "rotation"
    beta: float = Field(1.0, ge=0.0, description="commitment weight")
    dropout: bool = Field(True, description="quantizer dropout: M' ~ U{1..M} per training forward")
    laplace_eps: float = Field(1e-5, gt=0.0, description="Laplace smoothing of the cluster sizes")
    dead_code_threshold: float = Field(
        0.1, ge=0.0, description="EMA cluster size below which a code is re-initialised (0: never)"
    )
    eps: float = Field(1e-6, gt=0.0, description="norm guard of the rotation trick")


class HMPSpec(Spec):
    obs_dim: PositiveInt = Field(3 + 3 + 3 * _NJ, description="p_t: ang vel, gravity, q - q_nom, qdot, a_prev")
    motion_dim: PositiveInt = Field(2 * _NJ + 6, description="m_t: q, qdot, v_xy, yaw rate, height, roll, pitch")
    action_dim: PositiveInt = _NJ
    latent_dim: PositiveInt = 128
    history: HistoryEncoderSpec = HistoryEncoderSpec()
    ref_hidden: tuple[PositiveInt, ...] = Field((512, 256), description="E: hidden layer sizes")
    prop_hidden: tuple[PositiveInt, ...] = Field((512, 256), description="P: hidden layer sizes")
    decoder_hidden: tuple[PositiveInt, ...] = Field(
        (512, 256, 128), min_length=1, description="D: hidden sizes (each also receives [p, eta])"
    )
    rvq: RVQSpec = RVQSpec()
    normalize: bool = Field(True, description="running normalisation of p, hist and m")
    norm_eps: float = Field(1e-2, gt=0.0)

    @model_validator(mode="after")
    def _dims_agree(self) -> HMPSpec:
        if self.rvq.dim != self.latent_dim:
            raise ValueError(f"rvq.dim ({self.rvq.dim}) must equal latent_dim ({self.latent_dim})")
        return self


class ExpertSpec(Spec):
    """Sizes of the expert actor and its asymmetric critic."""

    history: HistoryEncoderSpec = HistoryEncoderSpec()
    encoder_dims: tuple[int, ...] = (512, 256)
    latent_dim: int = 128
    decoder_dims: tuple[int, ...] = (256, 128)
    critic_dims: tuple[int, ...] = (512, 256, 128)
    init_std: float = Field(1.0, gt=0)


class CodePolicySpec(Spec):
    """A code-selection task policy over a frozen HMP (paper Sec. III-C)."""

    type: Literal["code"] = "code"
    hmp: str = Field(description="the frozen HMP: a zoo id, hf://org/repo@<commit>/dir, or a folder (runs/hmp_rt/hmp)")
    estimator: Literal["rotation", "ste"] | None = Field(
        None, description="the RVQ estimator the HMP must have been distilled with (checked on load; null: any)"
    )
    active_depth: PositiveInt | None = Field(None, description="M_act: stages the policy selects (null: all M)")
    hidden_dims: tuple[PositiveInt, ...] = Field((512, 256, 128), min_length=1, description="F's hidden layers")
    critic_dims: tuple[PositiveInt, ...] = (512, 256, 128)
    stored_params: StoredParams = Field("log_prob", description="what the rollout keeps for the KL (distributions.py)")
    init_logit_scale: float = Field(0.01, gt=0, description="last layer scaled at init: near-uniform first policy")


class JointPolicySpec(Spec):
    """The Gaussian joint-space baseline: MLP over (p, eta, c), eta from its own trained history encoder."""

    type: Literal["joint"] = "joint"
    history: HistoryEncoderSpec = HistoryEncoderSpec()
    hidden_dims: tuple[PositiveInt, ...] = Field((512, 256, 128), min_length=1)
    critic_dims: tuple[PositiveInt, ...] = (512, 256, 128)
    init_std: float = Field(1.0, gt=0)

    def expert_spec(self) -> ExpertSpec:
        """The same sizes as an ``ExpertSpec`` (the network is the expert actor's: hidden = encoder + latent)."""
        return ExpertSpec(history=self.history, encoder_dims=self.hidden_dims[:-1], latent_dim=self.hidden_dims[-1],
                          decoder_dims=(), critic_dims=self.critic_dims, init_std=self.init_std)  # fmt: skip
