"""The HMP action interface (phase 3): code indices -> frozen HMP -> joint position targets.

A code policy acts with one code index a residual stage, ``(N, M)`` float32 (rsl-rl's action buffer is
float; ``MASKED_INDEX = -1`` beyond the active depth M_act). The env turns them into joint targets:

    eta = H(history)                                   the HMP's own frozen history encoder
    a   = D(p, eta, P(p, eta) + sum_{m < M_act} e^(m)_{k^(m)})   (N, 29), the frozen HMP (`HMP.act`)
    target = q_nom + action_scale * a                  as for every joint-space policy

p and history are the observation the policy acted on (``env.get_observations()``: noisy p_t and
[p_{t-H} .. p_{t-1}]), so the HMP sees exactly what it would see on the robot. ``env.joint_action`` is set
to a, which is what p_{t+1} reports as the previous action and what action-rate terms penalise.

Everything runs batched on the env's device under ``torch.no_grad``; the HMP is frozen (``HMP.freeze``:
eval mode for good, no gradients). The same ``decode`` serves evaluation and deployment of an exported
code policy (``hmpzoo.eval.policies.CodePolicyCheckpoint``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.models.hmp import HMP
from hmpzoo.tasks.observations import PROPRIO_DIM

if TYPE_CHECKING:
    from hmpzoo.envs.env import LocomotionEnv


class HMPAction:
    """Code indices ``(N, M)`` -> joint targets ``(N, 29)`` through a frozen HMP at active depth M_act.

    Attributes: ``hmp`` (frozen, on ``device``), ``active_depth`` (M_act), ``num_actions`` (M, what rsl-rl's
    actor outputs), ``num_codes`` (K), ``folder`` (the checkpoint folder the HMP was read from, or None).
    """

    def __init__(self, hmp: HMP, active_depth: int | None = None, device: torch.device | str | None = None,
                 folder: Path | None = None) -> None:  # fmt: skip
        s = hmp.spec
        if s.obs_dim != PROPRIO_DIM or s.action_dim != g1.NUM_JOINTS:
            raise ValueError(
                f"the HMP reads p of {s.obs_dim} and acts on {s.action_dim} joints; this env has p of "
                f"{PROPRIO_DIM} and {g1.NUM_JOINTS} joints"
            )
        self.num_actions, self.num_codes = s.rvq.stages, s.rvq.codes
        depth = self.num_actions if active_depth is None else int(active_depth)
        if not 1 <= depth <= self.num_actions:
            raise ValueError(
                f"active_depth={depth}: the HMP has {self.num_actions} stages (need 1..{self.num_actions})"
            )
        self.active_depth = depth
        self.device = torch.device(device) if device is not None else next(hmp.parameters()).device
        self.hmp = hmp.to(self.device).freeze()
        self.folder = folder
        self.nominal = torch.tensor(g1.NOMINAL_JOINT_POS, device=self.device)
        self.scale = torch.tensor(g1.ACTION_SCALE, device=self.device)

    @classmethod
    def from_pretrained(cls, folder: str | Path, active_depth: int | None = None,
                        device: torch.device | str = "cpu") -> HMPAction:  # fmt: skip
        """Load an HMP checkpoint folder (strictly) and freeze it."""
        return cls(HMP.from_pretrained(folder, device), active_depth, device, Path(folder))

    def indices(self, actions: Tensor) -> Tensor:
        """rsl-rl's float actions ``(N, M)`` -> int64 code indices ``(N, M)``; raises on a bad active index.

        Columns beyond M_act are not read (they hold ``MASKED_INDEX``); the active ones must be codes 0..K-1.
        """
        if actions.ndim != 2 or actions.shape[1] != self.num_actions:
            raise ValueError(f"code actions must be (N, {self.num_actions}), got {tuple(actions.shape)}")
        idx = actions.round().long()
        active = idx[:, : self.active_depth]
        if bool(((active < 0) | (active >= self.num_codes)).any()):
            raise ValueError(
                f"code indices of the {self.active_depth} active stages must lie in 0..{self.num_codes - 1}"
            )
        return idx

    @torch.no_grad()
    def decode(self, actions: Tensor, proprio: Tensor, history: Tensor, eta: Tensor | None = None) -> Tensor:
        """Joint actions a ``(N, 29)`` of the frozen HMP for code actions ``(N, M)``.

        proprio: p_t ``(N, 93)``; history: ``(N, H, 93)`` oldest first; eta: ``(N, de)`` if already encoded.
        """
        idx = self.indices(actions)
        if eta is None:
            eta = self.hmp.encode_history(history)
        return self.hmp.act(proprio, None, idx, self.active_depth, eta=eta)

    def targets(self, actions: Tensor, env: LocomotionEnv) -> Tensor:
        """Code actions ``(N, M)`` -> joint targets ``(N, 29)`` rad; sets ``env.joint_action`` to a ``(N, 29)``."""
        obs = env.get_observations()
        a = self.decode(actions, obs["proprio"], obs["history"])
        env.joint_action = a
        return self.nominal + self.scale * a

    def reset(self, env_ids: Tensor) -> None:
        """The HMP keeps no per-env state (the history lives in the env)."""
