"""Velocity tracking (phase 3): follow planar and yaw velocity commands in the base frame.

Commands c = (vx*, vy*, wz*) are drawn uniformly from a range that a curriculum widens
from forward walking to the final range, and resampled every `resample_s`. The robot
starts at the nominal pose; a fall (the shared definition of `hmpzoo.eval.metrics`)
ends the episode.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.eval.metrics import is_fallen, tilt_rad
from hmpzoo.tasks.config import CommandRange, Range, VelocityTaskSpec
from hmpzoo.tasks.curriculum import at_level, curriculum_level
from hmpzoo.utils.quat import projected_gravity, rotate_inverse

if TYPE_CHECKING:
    from hmpzoo.envs.env import LocomotionEnv
    from hmpzoo.envs.random import Draws


def lerp_range(a: Range, b: Range, level: float) -> Range:
    return (at_level(a[0], b[0], level), at_level(a[1], b[1], level))


def lerp_commands(a: CommandRange, b: CommandRange, level: float) -> CommandRange:
    return CommandRange(**{k: lerp_range(getattr(a, k), getattr(b, k), level) for k in ("vx", "vy", "wz")})


def sample_commands(r: CommandRange, standing_share: float, draws: Draws) -> Tensor:
    """(n, 3) [vx*, vy*, wz*] uniform in the range, one row per env of `draws`; a share `standing_share`
    set to exactly zero."""
    c = draws.uniform((r.vx[0], r.vy[0], r.wz[0]), (r.vx[1], r.vy[1], r.wz[1]))
    if standing_share > 0:
        c[draws.bernoulli(standing_share)] = 0.0
    return c


def base_velocity(qpos: Tensor, qvel: Tensor) -> tuple[Tensor, Tensor]:
    """Planar linear velocity (N, 2) and yaw rate (N,) in the base frame. qpos (N, 36), qvel (N, 35)."""
    lin_b = rotate_inverse(qpos[:, 3:7], qvel[:, :3])
    return lin_b[:, :2], qvel[:, 5]


def track_lin_vel(command: Tensor, lin_vel_b: Tensor, std: float) -> Tensor:
    """exp(-|c_xy - v_xy|^2 / std^2). command (N, 3), lin_vel_b (N, 2) -> (N,)."""
    return torch.exp(-(command[:, :2] - lin_vel_b).square().sum(-1) / std**2)


def track_ang_vel(command: Tensor, yaw_rate: Tensor, std: float) -> Tensor:
    """exp(-(c_wz - wz)^2 / std^2). command (N, 3), yaw_rate (N,) -> (N,)."""
    return torch.exp(-(command[:, 2] - yaw_rate).square() / std**2)


class VelocityTask:
    """Commands, rewards, terminations and observations of velocity tracking."""

    def __init__(self, spec: VelocityTaskSpec) -> None:
        self.spec = spec
        self.episode_length_s = spec.episode_length_s
        self.level = curriculum_level(0, spec.curriculum_iterations)

    def bind(self, env: LocomotionEnv) -> None:
        self.env, self.sim = env, env.sim
        n, dev = env.num_envs, env.device
        self.command = torch.zeros(n, 3, device=dev)
        self.timer = torch.zeros(n, device=dev)
        self.nominal = env.sim.robot.nominal_qpos
        self.torso = env.sim.robot.body_ids([g1.ANCHOR_BODY])[0]

    def set_curriculum(self, iteration: int) -> None:
        """Widen the command range linearly with the PPO iteration."""
        self.level = curriculum_level(iteration, self.spec.curriculum_iterations)

    def command_range(self) -> CommandRange:
        return lerp_commands(self.spec.initial, self.spec.final, self.level)

    def resample(self, env_ids: Tensor) -> None:
        """New commands for `env_ids` (n,) from the current curriculum range."""
        self.command[env_ids] = sample_commands(self.command_range(), self.spec.standing_share,
                                                self.env.rng.draws(env_ids))  # fmt: skip
        self.timer[env_ids] = self.spec.resample_s

    def reset(self, env_ids: Tensor) -> tuple[Tensor, Tensor]:
        self.resample(env_ids)
        n, dev = env_ids.numel(), self.env.device
        qpos = torch.as_tensor(self.nominal, dtype=torch.float32, device=dev).repeat(n, 1)
        return qpos, torch.zeros(n, self.sim.qvel.shape[1], device=dev)

    def advance(self) -> None:
        self.timer -= self.env.dt
        due = (self.timer <= 0).nonzero().squeeze(-1)
        if due.numel():
            self.resample(due)

    def fallen(self) -> Tensor:
        """The shared fall definition on the torso's tilt: (N,) bool."""
        return is_fallen(tilt_rad(quat_w=self.sim.body_quat_w[:, self.torso]))

    def terminated(self) -> Tensor:
        """Fallen (shared definition). Also records the velocity and fall state of this step
        for evaluation, before the env resets the fallen worlds."""
        self.last_fallen = self.fallen()
        self.last_velocity = base_velocity(self.sim.qpos, self.sim.qvel)
        return self.last_fallen

    def rewards(self) -> dict[str, Tensor]:
        w, dt = self.spec.rewards, self.env.dt
        lin_b, yaw_rate = base_velocity(self.sim.qpos, self.sim.qvel)
        g = projected_gravity(self.sim.qpos[:, 3:7])
        action_rate = (self.env.joint_action - self.env.prev_joint_action).square().sum(-1)
        return {
            "track_lin_vel": w.track_lin_vel * dt * track_lin_vel(self.command, lin_b, w.lin_vel_std),
            "track_ang_vel": w.track_ang_vel * dt * track_ang_vel(self.command, yaw_rate, w.ang_vel_std),
            "flat_orientation": w.flat_orientation * dt * g[:, :2].square().sum(-1),
            "action_rate": w.action_rate * dt * action_rate,
            "fall": w.fall * self.fallen().float(),
        }

    def truncated(self) -> Tensor:
        return torch.zeros_like(self.timer, dtype=torch.bool)

    def observations(self, p_noisy: Tensor, p_clean: Tensor) -> dict[str, Tensor]:
        lin_b = rotate_inverse(self.sim.qpos[:, 3:7], self.sim.qvel[:, :3])
        critic = torch.cat((p_clean, self.command, lin_b, self.sim.qpos[:, 2:3], self.env.physics_params), -1)
        return {"command": self.command, "critic": critic}
