"""The navigation protocol: scripted goal sequences (slalom, circle, high-curvature zigzag), one goal at a time.

Rollout i follows sequence i mod S of the protocol (`GoalSequence.goals()`, points in the
frame of the pose at which the sequence starts: x forward, y left). A goal is reached
when the pelvis is within `reach_radius_m` of it in the ground plane; the next one
appears at once; with `repeat`, a finished sequence starts again from the current pose.
No goal times out.

The policy sees the navigation task's observation: `command` (N, 3) = [goal x, goal y,
distance] of the current goal in the heading frame of the base, m (see
`hmpzoo.tasks.navigation`). Joint-space built-ins ignore it. No noise, pushes or
randomization. A fall (shared definition, torso tilt) ends a rollout's scored steps.

Table `episodes`, one row a rollout, over the steps before its first fall:
goals_reached, time_to_last_goal_s (time from the start to the last goal reached, 0
without one; the protocol's seconds_per_goal pools it over rollouts as a ratio),
seconds_per_goal_s (the same per rollout, `metrics.seconds_per_goal`), mean_speed_mps
(mean planar base speed), fell, survived_s.
"""

from __future__ import annotations

import torch

from hmpzoo import distributed
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.eval import metrics as M
from hmpzoo.eval.policies import Policy
from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.eval.results import Column, Table
from hmpzoo.sim.base import Sim
from hmpzoo.tasks.config import NavigationTaskSpec
from hmpzoo.tasks.navigation import NavigationTask, ScriptedGoals


def task_for(protocol: ProtocolSpec, num_envs: int) -> NavigationTask:
    """The navigation task with the protocol's goal sequences assigned round robin to `num_envs` rollouts.

    Assignment is by global env index, so a sharded run (torchrun) gives each rollout the same sequence.
    """
    nav = protocol.navigation
    assignment = (torch.arange(num_envs) + distributed.env_offset(num_envs)) % len(nav.sequences)
    goals = ScriptedGoals([s.goals() for s in nav.sequences], assignment, repeat=nav.repeat)
    spec = NavigationTaskSpec(episode_length_s=protocol.duration_s + 1.0, reach_radius_m=nav.reach_radius_m,
                              goal_timeout_s=None, curriculum_iterations=0)  # fmt: skip
    return NavigationTask(spec, goals)


@torch.inference_mode()
def run(policy: Policy, sim: Sim, protocol: ProtocolSpec) -> dict[str, Table]:
    """Roll out `policy` for protocol.duration_s on the scripted goals; table `episodes`.

    The policy observes {proprio (N, 93), history (N, 10, 93), command (N, 3) [goal x, goal y, distance]
    heading frame m, critic}; a velocity-command policy would need its own goal-to-velocity layer."""
    n = sim.num_envs
    task = task_for(protocol, n)
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=protocol.seed)
    steps, dev = round(protocol.duration_s / env.dt), env.device
    reached = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    fallen = torch.zeros(steps, n, dtype=torch.bool, device=dev)
    lin_vel_w = torch.zeros(steps, n, 3, device=dev)
    obs = env.get_observations()
    policy.reset(torch.arange(n, device=dev))
    for t in range(steps):
        obs, _, dones, _ = env.step(policy.act(obs))
        # the task's record of the state after the step, before the env reset fallen worlds
        reached[t], lin_vel_w[t] = task.last_reached, task.last_lin_vel_w
        fallen[t] = task.last_fallen | dones
        if dones.any():
            policy.reset(dones.nonzero().squeeze(-1))
    reached, fallen, lin_vel_w = reached.cpu(), fallen.cpu(), lin_vel_w.cpu()
    valid = M.valid_until_fall(fallen)
    reached &= valid
    goals = reached.sum(0)
    per_goal = M.seconds_per_goal(reached, env.dt)
    names = [s.name for s in protocol.navigation.sequences]
    seq = [names[i] for i in task.goals.assignment.cpu().tolist()]
    episodes = Table.from_columns(
        [Column(name="env", type="int"), Column(name="seed", type="int"), Column(name="sequence", type="str"),
         Column(name="goals_reached", type="int"),
         Column(name="time_to_last_goal_s", type="float", unit="s", description="0 without a goal reached"),
         Column(name="seconds_per_goal_s", type="float", unit="s"),
         Column(name="mean_speed_mps", type="float", unit="m/s", description="planar base speed"),
         Column(name="fell", type="bool"), Column(name="survived_s", type="float", unit="s")],
        {"env": torch.arange(n), "seed": [protocol.seed] * n, "sequence": seq, "goals_reached": goals,
         "time_to_last_goal_s": torch.nan_to_num(per_goal * goals, nan=0.0), "seconds_per_goal_s": per_goal,
         "mean_speed_mps": M.mean_speed_mps(lin_vel_w, valid), "fell": fallen.any(0),
         "survived_s": valid.sum(0).float() * env.dt},
    )  # fmt: skip
    return {"episodes": episodes}
