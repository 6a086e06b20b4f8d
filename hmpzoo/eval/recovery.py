"""The recovery protocol: velocity tracking under a strong base-velocity kick every few seconds; falls are not terminal.

Every rollout starts standing at the nominal pose and tracks random velocity commands
(the protocol's `commands`). From `first_kick_s` on, every `kick_interval_s`, the base
linear velocity changes by one of the protocol's `kicks` (5 m/s sagittal or 3 m/s
lateral, in the pelvis heading frame, axis by `kick_choice` and sign at random), through
the recovery task (`hmpzoo.tasks.recovery`, no fallen starts here). No noise, pushes
or randomization.

The policy sees the velocity task's observation: `command` (N, 3) = [vx*, vy*, wz*],
base frame. A fall starts at a step with torso tilt > 70 deg and ends at the first
upright step (tilt < 30 deg and pelvis > 0.5 m), the shared definitions, found by
`metrics.fall_events`; a fall is recovered if it ends within `recovery_window_s`; falls
whose window runs past the end of the rollout without a recovery are censored (not
counted). Times are those at the end of the control step, s.

Tables: `episodes` (one row a rollout: falls, falls_counted, recovered, fell, kicks,
fallen_s, sim_reset) and `falls` (one row a fall: env, t_fall_s, t_upright_s, recovery_time_s,
recovered, censored), which the report draws as the recovery timeline.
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
from hmpzoo.tasks.config import CommandRange, KickSpec, RecoveryTaskSpec
from hmpzoo.tasks.recovery import RecoveryTask


def task_for(protocol: ProtocolSpec) -> RecoveryTask:
    r = protocol.recovery
    c = r.commands
    spec = RecoveryTaskSpec(
        episode_length_s=protocol.duration_s + 1.0,
        commands=CommandRange(vx=(c.vx_mps.low, c.vx_mps.high), vy=(c.vy_mps.low, c.vy_mps.high),
                              wz=(c.wz_radps.low, c.wz_radps.high)),
        resample_s=c.resample_s, standing_share=c.standing_share, fallen_start_share=0.0,
        kicks=[KickSpec(axis=k.axis, speed_mps=k.speed_mps) for k in r.kicks], kick_choice=r.kick_choice,
        first_kick_s=(r.first_kick_s, r.first_kick_s), kick_interval_s=(r.kick_interval_s, r.kick_interval_s),
        curriculum_iterations=0,
    )  # fmt: skip
    return RecoveryTask(spec)


def _count(env: torch.Tensor, n: int) -> torch.Tensor:
    return torch.bincount(env, minlength=n)


@torch.inference_mode()
def run(policy: Policy, sim: Sim, protocol: ProtocolSpec) -> dict[str, Table]:
    """Roll out `policy` for protocol.duration_s under kicks; tables `episodes` and `falls`.

    The policy observes {proprio (N, 93), history (N, 10, 93), command (N, 3) [vx*, vy*, wz*] base frame,
    critic}."""
    task = task_for(protocol)
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=protocol.seed)
    steps, n, dev = round(protocol.duration_s / env.dt), env.num_envs, env.device
    fallen = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    upright = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    kicked = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    reset = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    obs = env.get_observations()
    policy.reset(torch.arange(n, device=dev))
    for t in range(steps):
        obs, _, dones, _ = env.step(policy.act(obs))
        fallen[t], upright[t], kicked[t], reset[t] = task.last_fallen, task.last_upright, task.last_kicked, dones
        if dones.any():  # only a world that went non-finite (falls are not terminal)
            policy.reset(dones.nonzero().squeeze(-1))
    fallen, upright, kicked, reset = fallen.cpu(), upright.cpu(), kicked.cpu(), reset.cpu()
    # a world the simulator had to reset (non-finite state) never recovers through that reset: from then on
    # it counts as fallen and not upright
    broken = torch.cumsum(reset.int(), 0) > 0
    fallen, upright = fallen | broken, upright & ~broken
    ev = M.fall_events(fallen, upright, env.dt, protocol.recovery.recovery_window_s)
    dt = env.dt
    episodes = Table.from_columns(
        [Column(name="env", type="int"), Column(name="seed", type="int"),
         Column(name="falls", type="int", description="fall events"),
         Column(name="falls_counted", type="int", description="falls whose recovery window is inside the rollout"),
         Column(name="recovered", type="int", description="falls upright again within the window"),
         Column(name="fell", type="bool"), Column(name="kicks", type="int"),
         Column(name="fallen_s", type="float", unit="s", description="time with torso tilt > 70 deg"),
         Column(name="sim_reset", type="bool", description="the world went non-finite and was reset")],
        {"env": torch.arange(n), "seed": [protocol.seed] * n, "falls": _count(ev.env, n),
         "falls_counted": _count(ev.env[~ev.censored], n), "recovered": _count(ev.env[ev.recovered], n),
         "fell": fallen.any(0), "kicks": kicked.sum(0), "fallen_s": fallen.sum(0).float() * dt,
         "sim_reset": reset.any(0)},
    )  # fmt: skip
    t_up = torch.where(ev.upright_step >= 0, (ev.upright_step + 1).double() * dt, torch.nan)
    falls = Table.from_columns(
        [Column(name="env", type="int"), Column(name="t_fall_s", type="float", unit="s"),
         Column(name="t_upright_s", type="float", unit="s", description="null: never upright again"),
         Column(name="recovery_time_s", type="float", unit="s"), Column(name="recovered", type="bool"),
         Column(name="censored", type="bool")],
        {"env": ev.env, "t_fall_s": (ev.fall_step + 1).double() * dt, "t_upright_s": t_up,
         "recovery_time_s": ev.recovery_time_s, "recovered": ev.recovered, "censored": ev.censored},
    )  # fmt: skip
    return {"episodes": episodes, "falls": falls}
