"""A stand-in env for task unit tests: the attributes a task reads, with hand-set state (no physics)."""

from __future__ import annotations

from types import SimpleNamespace

import torch

from hmpzoo.assets.robot import Robot


class FakeSim:
    """qpos (N, 36), qvel (N, 35), body_quat_w (N, 30, 4) set by hand; kick() records its calls."""

    def __init__(self, robot: Robot, n: int) -> None:
        self.robot, self.num_envs = robot, n
        self.qpos = torch.as_tensor(robot.nominal_qpos, dtype=torch.float32).repeat(n, 1)
        self.qvel = torch.zeros(n, robot.model.nv)
        self.body_quat_w = torch.tensor([1.0, 0.0, 0.0, 0.0]).repeat(n, len(robot.body_names), 1)
        self.kicks: list[tuple[torch.Tensor, torch.Tensor]] = []

    def kick(self, env_ids: torch.Tensor, dv: torch.Tensor) -> None:
        self.kicks.append((env_ids.clone(), dv.clone()))
        self.qvel[env_ids, :6] += dv


def fake_env(robot: Robot, n: int, dt: float = 0.02, seed: int = 0) -> SimpleNamespace:
    sim = FakeSim(robot, n)
    return SimpleNamespace(
        sim=sim, num_envs=n, device=torch.device("cpu"), dt=dt, generator=torch.Generator().manual_seed(seed),
        joint_action=torch.zeros(n, 29), prev_joint_action=torch.zeros(n, 29), physics_params=torch.zeros(n, 4),
    )  # fmt: skip
