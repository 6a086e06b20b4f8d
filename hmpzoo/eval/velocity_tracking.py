"""The velocity_tracking protocol: random velocity commands in the final range, fixed seeds.

No observation noise, pushes or randomization (as in the authors' own evaluation); each
rollout is scored over its steps before its first fall. Each env draws from its own random stream
(`hmpzoo.envs.random`), so every policy is scored on the same commands up to its first fall: the rows of
two results pair up exactly for `hmpzoo eval compare`.
"""

from __future__ import annotations

import torch

from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.eval import metrics as M
from hmpzoo.eval.policies import Policy
from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.eval.results import Column, Table
from hmpzoo.sim.base import Sim
from hmpzoo.tasks.config import CommandRange, VelocityTaskSpec
from hmpzoo.tasks.velocity import VelocityTask


def task_for(protocol: ProtocolSpec) -> VelocityTask:
    c = protocol.velocity_tracking.commands
    final = CommandRange(vx=(c.vx_mps.low, c.vx_mps.high), vy=(c.vy_mps.low, c.vy_mps.high),
                         wz=(c.wz_radps.low, c.wz_radps.high))  # fmt: skip
    spec = VelocityTaskSpec(episode_length_s=protocol.duration_s + 1.0, resample_s=c.resample_s,
                            final=final, curriculum_iterations=0, standing_share=c.standing_share)  # fmt: skip
    return VelocityTask(spec)


@torch.inference_mode()
def run(policy: Policy, sim: Sim, protocol: ProtocolSpec) -> dict[str, Table]:
    """Roll out `policy` for protocol.duration_s in every env; per-episode and per-segment tables."""
    task = task_for(protocol)
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=protocol.seed)
    steps = round(protocol.duration_s / env.dt)
    n = env.num_envs
    cmd = torch.zeros(steps, n, 3, device=env.device)
    achieved = torch.zeros(steps, n, 3, device=env.device)
    fallen = torch.zeros(steps, n, dtype=torch.bool, device=env.device)
    obs = env.get_observations()
    policy.reset(torch.arange(n, device=env.device))
    for t in range(steps):
        cmd[t] = task.command
        obs, _, dones, _ = env.step(policy.act(obs))
        # state after the step, before the env reset a fallen world: read the task's record of it
        lin_b, yaw_rate = task.last_velocity
        achieved[t, :, :2], achieved[t, :, 2] = lin_b, yaw_rate
        fallen[t] = task.last_fallen
        if dones.any():
            policy.reset(dones.nonzero().squeeze(-1))
    valid = M.valid_until_fall(fallen)
    episodes = Table.from_columns(
        [Column(name="env", type="int"), Column(name="seed", type="int"),
         Column(name="lin_vel_rmse_mps", type="float", unit="m/s"),
         Column(name="ang_vel_rmse_radps", type="float", unit="rad/s"),
         Column(name="fell", type="bool"), Column(name="survived_s", type="float", unit="s")],
        {"env": torch.arange(n), "seed": [protocol.seed] * n,
         "lin_vel_rmse_mps": M.lin_vel_rmse_mps(cmd, achieved, valid),
         "ang_vel_rmse_radps": M.ang_vel_rmse_radps(cmd[..., 2], achieved[..., 2], valid),
         "fell": fallen.any(0), "survived_s": valid.sum(0).float() * env.dt},
    )  # fmt: skip
    return {"episodes": episodes, "segments": _segments(cmd, achieved, valid, task.spec.resample_s, env.dt)}


def _segments(cmd, achieved, valid, resample_s: float, dt: float) -> Table:
    """Mean achieved velocity over each command segment of each rollout (valid steps only).

    Rows in (segment, env) order; a rollout's valid steps are a prefix, so its rows are segments 0, 1, ...
    """
    seg = max(1, round(resample_s / dt))
    steps, n, _ = cmd.shape
    k = steps // seg
    c = cmd[: k * seg].reshape(k, seg, n, 3)[:, 0]  # (k, N, 3) the command of each segment
    v = valid[: k * seg].reshape(k, seg, n).float()
    # summed in float64: a rollout's means must not depend on the batch's width (see M.masked_time_mean)
    total = (achieved[: k * seg].reshape(k, seg, n, 3) * v.unsqueeze(-1)).sum(1, dtype=torch.float64)
    a = (total / v.sum(1).clamp(min=1).unsqueeze(-1)).float()
    keep = v.sum(1) > 0
    names = ["cmd_vx_mps", "cmd_vy_mps", "cmd_wz_radps", "vx_mps", "vy_mps", "wz_radps"]
    cols = [Column(name="env", type="int"), Column(name="segment", type="int")]
    cols += [Column(name=x, type="float", unit="rad/s" if "wz" in x else "m/s") for x in names]
    env, segment = torch.arange(n).expand(k, n), torch.arange(k).unsqueeze(1).expand(k, n)
    data = {"env": env[keep.cpu()], "segment": segment[keep.cpu()]}
    data |= {names[i]: c[..., i][keep] for i in range(3)} | {names[3 + i]: a[..., i][keep] for i in range(3)}
    return Table.from_columns(cols, data)
