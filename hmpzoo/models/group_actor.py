"""The observation layout every hmpzoo actor reads, as an rsl-rl `MLPModel` base class."""

from __future__ import annotations

from rsl_rl.models import MLPModel
from tensordict import TensorDict


class GroupActor(MLPModel):
    """An rsl-rl actor over the env's groups `proprio` (N, dp), `history` (N, H, dp) and `command` (N, dc).

    Its MLP reads the latent [p̄ (dp), η (eta_dim), c̄ (dc)]; subclasses set `p_dim`, `eta_dim` and `c_dim`
    before `MLPModel.__init__` (which asks for the latent size) and build the encoder of η.
    """

    GROUPS = ["proprio", "history", "command"]
    p_dim: int
    eta_dim: int
    c_dim: int

    def _get_obs_dim(self, obs: TensorDict, obs_groups: dict[str, list[str]], obs_set: str) -> tuple[list[str], int]:
        groups = obs_groups[obs_set]
        if groups != self.GROUPS:
            raise ValueError(f"{type(self).__name__} reads groups {self.GROUPS}, not {groups}")
        return groups, obs["proprio"].shape[-1] + obs["command"].shape[-1]

    def _get_latent_dim(self) -> int:
        return self.p_dim + self.eta_dim + self.c_dim
