"""The motion-imitation expert's actor, as an rsl-rl model.

a = Dec(Enc(p̄, η, m̄)),  η = H([p̄_{t-H}..p̄_{t-1}]),  p̄, m̄ normalized with running statistics.
The encoder maps (p, η, m) to a latent of `latent_dim`; the decoder maps it to the 29 joint
actions (means of rsl-rl's Gaussian; its std is a learned scalar per joint).
"""

from __future__ import annotations

import torch
from pydantic import Field
from rsl_rl.models import MLPModel
from rsl_rl.modules import EmpiricalNormalization
from tensordict import TensorDict
from torch import Tensor

from hmpzoo.models.history import HistoryEncoder, HistoryEncoderSpec
from hmpzoo.specs.base import Spec


class ExpertSpec(Spec):
    """Sizes of the expert actor and its asymmetric critic."""

    history: HistoryEncoderSpec = HistoryEncoderSpec()
    encoder_dims: tuple[int, ...] = (512, 256)
    latent_dim: int = 128
    decoder_dims: tuple[int, ...] = (256, 128)
    critic_dims: tuple[int, ...] = (512, 256, 128)
    init_std: float = Field(1.0, gt=0)


class ExpertActor(MLPModel):
    """rsl-rl actor over observation groups `proprio` (N, 93), `history` (N, H, 93), `command` (N, 64)."""

    def __init__(
        self,
        obs: TensorDict,
        obs_groups: dict[str, list[str]],
        obs_set: str,
        output_dim: int,
        spec: dict | None = None,
        activation: str = "elu",
        obs_normalization: bool = True,
        distribution_cfg: dict | None = None,
    ) -> None:
        s = ExpertSpec.model_validate(spec or {})
        self.p_dim, self.m_dim, self.eta_dim = obs["proprio"].shape[-1], obs["command"].shape[-1], s.history.out_dim
        hidden = (*s.encoder_dims, s.latent_dim, *s.decoder_dims)
        super().__init__(obs, obs_groups, obs_set, output_dim, hidden, activation, False, distribution_cfg)
        self.obs_normalization = obs_normalization
        self.history_encoder = HistoryEncoder(self.p_dim, s.history)
        self.p_normalizer = EmpiricalNormalization(self.p_dim)
        self.m_normalizer = EmpiricalNormalization(self.m_dim)

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups = obs_groups[obs_set]
        if groups != ["proprio", "history", "command"]:
            raise ValueError(f"the expert actor reads groups [proprio, history, command], not {groups}")
        return groups, obs["proprio"].shape[-1] + obs["command"].shape[-1]

    def _get_latent_dim(self) -> int:
        return self.p_dim + self.eta_dim + self.m_dim

    def get_latent(self, obs: TensorDict, masks: Tensor | None = None, hidden_state=None) -> Tensor:
        """(N, 93 + 128 + 64): normalized p_t, η_t, normalized m_t."""
        p = self.p_normalizer(obs["proprio"])
        eta = self.history_encoder(self.p_normalizer(obs["history"]))
        return torch.cat((p, eta, self.m_normalizer(obs["command"])), -1)

    def update_normalization(self, obs: TensorDict) -> None:
        if self.obs_normalization:
            self.p_normalizer.update(obs["proprio"])
            self.m_normalizer.update(obs["command"])
