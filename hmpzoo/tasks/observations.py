"""Observation pieces shared by every task: the proprioceptive vector p_t and its history.

p_t = [base angular velocity (base frame, 3), projected gravity (3), q - q_nom (29),
       q̇ (29), a_{t-1} (29)]  -> 93 values.
"""

from __future__ import annotations

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.envs.config import NoiseSpec
from hmpzoo.sim.base import Sim
from hmpzoo.utils.quat import projected_gravity
from hmpzoo.utils.tensors import const

PROPRIO_DIM = 3 + 3 + 3 * g1.NUM_JOINTS  # 93


def proprio_clean(sim: Sim, last_action: Tensor) -> Tensor:
    """p_t without noise: (N, 93). last_action: (N, 29)."""
    base_quat = sim.qpos[:, 3:7]
    nominal = const(tuple(g1.NOMINAL_JOINT_POS), sim.qpos.device, sim.qpos.dtype)
    return torch.cat(
        (sim.qvel[:, 3:6], projected_gravity(base_quat), sim.joint_pos - nominal, sim.joint_vel, last_action),
        -1,
    )


def noise_scale(noise: NoiseSpec, device: torch.device | str = "cpu") -> Tensor:
    """Half-widths (93,) of the uniform noise on each entry of p_t (the action is not noised)."""
    n = g1.NUM_JOINTS
    parts = [noise.base_ang_vel] * 3 + [noise.projected_gravity] * 3 + [noise.joint_pos] * n + [noise.joint_vel] * n
    return torch.tensor(parts + [0.0] * n, device=device)


def add_noise(p: Tensor, scale: Tensor, u: Tensor) -> Tensor:
    """p + U(-scale, scale) from uniforms u in [0, 1): (N, 93) -> (N, 93)."""
    return p + (2.0 * u - 1.0) * scale


class History:
    """The last `length` observations per env, oldest first: `get()` -> (N, length, dim).

    `push(x)` appends x (N, dim) and drops the oldest; `reset(env_ids)` zeroes those envs.
    """

    def __init__(self, num_envs: int, length: int, dim: int, device: torch.device | str = "cpu") -> None:
        self.buf = torch.zeros(num_envs, length, dim, device=device)

    def push(self, x: Tensor) -> None:
        self.buf = torch.cat((self.buf[:, 1:], x.unsqueeze(1)), 1)

    def reset(self, env_ids: Tensor) -> None:
        self.buf[env_ids] = 0.0

    def get(self) -> Tensor:
        return self.buf
