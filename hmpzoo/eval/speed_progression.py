"""The speed_progression protocol: forward speeds v* = 0, 0.5, ..., 3.0 m/s held in turn along a fixed heading.

Every rollout runs the whole progression (`speeds_mps`, each held `hold_s`) from the
nominal pose. The policy sees the velocity task's observation: `command` (N, 3) =
[vx*, vy*, wz*] in the base frame, with vx* = v* of the current hold, vy* = 0 and
wz* = clamp(heading_gain * wrap(heading_rad - yaw), +/- max_yaw_rate_radps) from a
proportional heading controller on the pelvis yaw, updated every control step. No
observation noise, pushes or randomization.

A fall (the shared definition, as in velocity_tracking) ends a rollout's scored steps:
the env restarts the robot, but nothing after its first fall counts, and the rollout
counts as fallen in that hold and every later one. Per rollout and hold (table
`speed`, one row each), over the hold's scored steps after its first `settle_s`:

- v_mean_mps: mean speed along the target heading (world frame), m/s;
- lin_vel_rmse_mps: planar velocity RMSE against (v*, 0) in the target-heading frame;
- action_rate: mean ||a_t - a_{t-1}|| of the joint-space action `env.joint_action`;
- fell: fallen at some step up to the end of the hold.

Table `episodes`: one row a rollout (fell anywhere in the progression, time survived).
The report plots `speed` (v_target_mps vs v_mean_mps).
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.eval import metrics as M
from hmpzoo.eval.policies import Policy
from hmpzoo.eval.protocol import ProtocolSpec, SpeedProgressionSpec
from hmpzoo.eval.results import Column, Table
from hmpzoo.sim.base import Sim
from hmpzoo.tasks.config import VelocityTaskSpec
from hmpzoo.tasks.velocity import VelocityTask
from hmpzoo.utils.quat import yaw


def wrap_angle(a: Tensor) -> Tensor:
    """Angle wrapped to (-pi, pi]. (...) rad -> (...) rad."""
    return a - 2.0 * math.pi * torch.ceil((a - math.pi) / (2.0 * math.pi))


def heading_yaw_rate(base_yaw: Tensor, heading_rad: float, gain: float, max_rate: float) -> Tensor:
    """P heading controller: clamp(gain * wrap(heading - yaw), +/- max_rate). (N,) rad -> (N,) rad/s."""
    return (gain * wrap_angle(heading_rad - base_yaw)).clamp(-max_rate, max_rate)


class ProgressionTask(VelocityTask):
    """The velocity task with its commands scripted: v* of the current hold, vy* = 0, yaw rate from the
    heading controller. `steps` counts control steps since the start of the progression."""

    def __init__(self, spec: VelocityTaskSpec, progression: SpeedProgressionSpec, dt: float) -> None:
        super().__init__(spec)
        self.progression, self.steps = progression, 0
        self.hold_steps = max(1, round(progression.hold_s / dt))

    def target_speed(self) -> float:
        p = self.progression
        return p.speeds_mps[min(self.steps // self.hold_steps, len(p.speeds_mps) - 1)]

    def _command(self, quat_w: Tensor) -> Tensor:
        p = self.progression
        wz = heading_yaw_rate(yaw(quat_w), p.heading_rad, p.heading_gain, p.max_yaw_rate_radps)
        c = torch.zeros(len(quat_w), 3, device=quat_w.device)
        c[:, 0], c[:, 2] = self.target_speed(), wz
        return c

    def resample(self, env_ids: Tensor) -> None:
        """Envs starting an episode get the scheduled command for the nominal pose they start in."""
        quat = torch.as_tensor(self.nominal[3:7], dtype=torch.float32, device=self.env.device)
        self.command[env_ids] = self._command(quat.expand(env_ids.numel(), -1))
        self.timer[env_ids] = math.inf

    def advance(self) -> None:
        self.steps += 1
        self.command[:] = self._command(self.sim.qpos[:, 3:7])


def _speed_table(protocol: ProtocolSpec, cmd_h, ach_h, actions, fallen, hold_steps: int, dt: float) -> Table:
    """Rows (env, v*) from per-step arrays: cmd_h, ach_h (T, N, 2) heading frame, actions (T, N, 29)."""
    p = protocol.speed_progression
    steps, n = fallen.shape
    valid = M.valid_until_fall(fallen)
    settle = round(p.settle_s / dt)
    in_hold = torch.arange(steps) % hold_steps >= settle
    hold_of = torch.arange(steps) // hold_steps
    rows = {k: [] for k in ("env", "v_target_mps", "v_mean_mps", "lin_vel_rmse_mps", "action_rate", "fell",
                            "scored_s")}  # fmt: skip
    for k, v in enumerate(p.speeds_mps):
        mask = valid & (in_hold & (hold_of == k)).unsqueeze(-1)
        end = min((k + 1) * hold_steps, steps) - 1
        rows["env"].append(torch.arange(n))
        rows["v_target_mps"].append(torch.full((n,), float(v), dtype=torch.float64))
        rows["v_mean_mps"].append(M.masked_time_mean(ach_h[..., 0], mask))
        rows["lin_vel_rmse_mps"].append(M.lin_vel_rmse_mps(cmd_h, ach_h, mask))
        rows["action_rate"].append(M.action_rate(actions, mask))
        rows["fell"].append(~valid[end])
        rows["scored_s"].append(mask.sum(0).float() * dt)
    cols = [
        Column(name="env", type="int"),
        Column(name="v_target_mps", type="float", unit="m/s"),
        Column(name="v_mean_mps", type="float", unit="m/s", description="mean speed along the heading"),
        Column(name="lin_vel_rmse_mps", type="float", unit="m/s", description="vs (v*, 0), heading frame"),
        Column(name="action_rate", type="float", description="mean |a_t - a_{t-1}|, joint actions"),
        Column(name="fell", type="bool", description="fallen by the end of this hold"),
        Column(name="scored_s", type="float", unit="s", description="settled steps before the first fall"),
    ]
    return Table.from_columns(cols, {k: torch.cat(v) for k, v in rows.items()})  # fmt: skip


@torch.inference_mode()
def run(policy: Policy, sim: Sim, protocol: ProtocolSpec) -> dict[str, Table]:
    """Roll out the progression in every env: tables `speed` (rollout x v*) and `episodes` (rollout).

    The policy observes {proprio (N, 93), history (N, 10, 93), command (N, 3) [v*, 0, wz* of the heading
    controller] base frame, critic}, as in velocity tracking."""
    p = protocol.speed_progression
    spec = VelocityTaskSpec(episode_length_s=p.duration_s + 1.0, resample_s=p.duration_s + 1.0,
                            curriculum_iterations=0)  # fmt: skip
    task = ProgressionTask(spec, p, sim.spec.control_dt)
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=protocol.seed)
    steps, n, dev = task.hold_steps * len(p.speeds_mps), env.num_envs, env.device
    cmd_h = torch.zeros(steps, n, 2, device=dev)  # (v*, 0): the target in the heading frame
    ach_h = torch.zeros(steps, n, 2, device=dev)  # achieved (along, across) the heading, m/s
    actions = torch.zeros(steps, n, g1.NUM_JOINTS, device=dev)  # joint-space action of each step
    fallen = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    obs = env.get_observations()
    policy.reset(torch.arange(n, device=dev))
    for t in range(steps):
        cmd_h[t, :, 0] = task.command[:, 0]
        obs, _, dones, _ = env.step(policy.act(obs))
        # read after the step; worlds the env reset in it (fall, NaN) are fallen, so never scored
        lin_w = sim.qvel[:, :3]
        ach_h[t, :, 0] = M.speed_along_heading_mps(lin_w, p.heading_rad)
        ach_h[t, :, 1] = M.speed_along_heading_mps(lin_w, p.heading_rad + 0.5 * math.pi)
        actions[t] = env.joint_action
        fallen[t] = task.last_fallen | dones
        if dones.any():
            policy.reset(dones.nonzero().squeeze(-1))
    cmd_h, ach_h, actions, fallen = cmd_h.cpu(), ach_h.cpu(), actions.cpu(), fallen.cpu()
    valid = M.valid_until_fall(fallen)
    episodes = Table.from_columns(
        [Column(name="env", type="int"), Column(name="seed", type="int"), Column(name="fell", type="bool"),
         Column(name="survived_s", type="float", unit="s")],
        {"env": torch.arange(n), "seed": [protocol.seed] * n, "fell": fallen.any(0),
         "survived_s": valid.sum(0).float() * env.dt},
    )  # fmt: skip
    return {"speed": _speed_table(protocol, cmd_h, ach_h, actions, fallen, task.hold_steps, env.dt),
            "episodes": episodes}  # fmt: skip
