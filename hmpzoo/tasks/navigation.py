"""Point-goal navigation (phase 3): walk to a goal given relative to the base; a new goal on arrival.

The task observation (`command` group) is (N, 3) = [goal x, goal y, distance] with the
goal in the **heading frame** of the base (origin at the pelvis, x along the pelvis
heading projected on the ground, z up; tilt is left out so that a swaying torso does not
swing the goal), in m. The distance is the planar distance, m (= |goal xy|, given
explicitly so that a policy need not compute a norm).

Reward: progress = the decrease of the planar distance to the current goal over the step
(weight x approach speed x dt, the speed clipped to `progress_clip_mps` so that a kick or
a teleporting reset earns nothing), a bonus on arrival, and the usual posture and
smoothness penalties. A goal is reached within `reach_radius_m`; the next one appears at
once. Goals come from a `GoalSource`: `RingGoals` (training: uniform over a ring around
the robot) or `ScriptedGoals` (evaluation: fixed sequences in each rollout's start frame).
A fall (the shared definition of `hmpzoo.eval.metrics`, torso tilt) ends the episode.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Protocol

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.eval.metrics import goal_reached, is_fallen, tilt_rad
from hmpzoo.tasks.config import GoalRingSpec, NavigationTaskSpec
from hmpzoo.tasks.curriculum import at_level, curriculum_level
from hmpzoo.utils.quat import projected_gravity, rotate_inverse, yaw

if TYPE_CHECKING:
    from hmpzoo.envs.env import LocomotionEnv
    from hmpzoo.envs.random import EnvRandom

COMMAND_DIM = 3  # [goal x, goal y, distance], heading frame, m


# --- pure term functions ---------------------------------------------------------------


def goal_in_heading_frame(goal_w: Tensor, base_pos_w: Tensor, base_quat_w: Tensor) -> Tensor:
    """The goal relative to the base in its heading frame (yaw only), m.

    goal_w (N, 2) world xy; base_pos_w (N, >=2) world; base_quat_w (N, 4) w x y z -> (N, 2).
    """
    d = goal_w - base_pos_w[:, :2]
    h = yaw(base_quat_w)
    c, s = torch.cos(h), torch.sin(h)
    return torch.stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]), -1)


def goal_command(goal_b: Tensor) -> Tensor:
    """The `command` observation: [x, y, |(x, y)|]. goal_b (N, 2) heading frame, m -> (N, 3)."""
    return torch.cat((goal_b, goal_b.norm(dim=-1, keepdim=True)), -1)


def approach_speed(prev_dist: Tensor, dist: Tensor, dt: float, clip_mps: float) -> Tensor:
    """Decrease of the goal distance per second, clipped to +/- clip_mps. (N,), (N,) m -> (N,) m/s."""
    return ((prev_dist - dist) / dt).clamp(-clip_mps, clip_mps)


def sample_ring(u: Tensor, min_r: float, max_r: float) -> Tensor:
    """Offsets uniform over the area of the ring min_r <= |x| <= max_r, any angle, from uniforms u (n, 2)
    in [0, 1): (n, 2) m."""
    r = torch.sqrt(min_r**2 + (max_r**2 - min_r**2) * u[:, 0])
    a = 2.0 * math.pi * u[:, 1]
    return torch.stack((r * torch.cos(a), r * torch.sin(a)), -1)


def start_frame_to_world(points: Tensor, origin_w: Tensor, origin_yaw: Tensor) -> Tensor:
    """Points in a start frame (x forward, y left) to world xy. (n, 2), (n, 2), (n,) rad -> (n, 2) m."""
    c, s = torch.cos(origin_yaw), torch.sin(origin_yaw)
    x, y = points[:, 0], points[:, 1]
    return origin_w + torch.stack((c * x - s * y, s * x + c * y), -1)


# --- goal sources ----------------------------------------------------------------------


class GoalSource(Protocol):
    """Where goals come from. All goals are world xy (n, 2), m."""

    def bind(self, num_envs: int, device: torch.device, rng: EnvRandom) -> None: ...

    def first(self, env_ids: Tensor, base_pos_w: Tensor, base_yaw: Tensor) -> Tensor:
        """The first goal of a new episode of envs `env_ids` (n,), from the start pose (n, 2), (n,)."""

    def next(self, env_ids: Tensor, base_pos_w: Tensor, base_yaw: Tensor) -> Tensor:
        """The goal after the current one was reached (or timed out), from the current pose."""

    def exhausted(self) -> Tensor:
        """(N,) bool: no goal is left (the current one cannot be reached again)."""


class RingGoals:
    """Goals uniform over a ring around the current base position (training)."""

    def __init__(self, spec: GoalRingSpec) -> None:
        self.spec = spec
        self.level = 1.0  # curriculum level, set by the task

    def bind(self, num_envs: int, device: torch.device, rng: EnvRandom) -> None:
        self.rng = rng
        self._none_left = torch.zeros(num_envs, dtype=torch.bool, device=device)

    def first(self, env_ids: Tensor, base_pos_w: Tensor, base_yaw: Tensor) -> Tensor:
        return self.next(env_ids, base_pos_w, base_yaw)

    def next(self, env_ids: Tensor, base_pos_w: Tensor, base_yaw: Tensor) -> Tensor:
        s = self.spec
        outer = at_level(s.initial_max_radius_m, s.max_radius_m, self.level)
        off = sample_ring(self.rng.draws(env_ids).rand(2), s.min_radius_m, outer)
        return base_pos_w[:, :2] + off

    def exhausted(self) -> Tensor:
        return self._none_left


class ScriptedGoals:
    """Fixed goal sequences (evaluation): env i follows sequence `assignment[i]`.

    sequences: S lists of points in the frame of the pose at which the sequence starts
    (x forward, y left), m. With `repeat`, a finished sequence starts again from the
    current pose; without, the last goal stays and `exhausted()` turns True.
    """

    def __init__(self, sequences: Sequence[Sequence[tuple[float, float]]], assignment: Tensor, repeat: bool) -> None:
        if not sequences or any(len(s) == 0 for s in sequences):
            raise ValueError("every goal sequence needs at least one point")
        self.sequences, self.repeat = [list(s) for s in sequences], repeat
        self.assignment = assignment.long()
        if int(self.assignment.min()) < 0 or int(self.assignment.max()) >= len(sequences):
            raise ValueError(f"assignment outside [0, {len(sequences)})")

    def bind(self, num_envs: int, device: torch.device, rng: EnvRandom) -> None:
        if self.assignment.numel() != num_envs:
            raise ValueError(f"{self.assignment.numel()} sequence assignments for {num_envs} envs")
        longest = max(len(s) for s in self.sequences)
        pts = torch.zeros(len(self.sequences), longest, 2)
        for i, s in enumerate(self.sequences):
            pts[i, : len(s)] = torch.tensor(s, dtype=torch.float32)
        self.points = pts.to(device)  # (S, L, 2), start frame
        self.lengths = torch.tensor([len(s) for s in self.sequences], device=device)  # (S,)
        self.assignment = self.assignment.to(device)
        self.index = torch.zeros(num_envs, dtype=torch.long, device=device)  # current goal of each env
        self.origin = torch.zeros(num_envs, 2, device=device)  # start frame of the current pass, world
        self.origin_yaw = torch.zeros(num_envs, device=device)
        self._done = torch.zeros(num_envs, dtype=torch.bool, device=device)

    def _goal(self, env_ids: Tensor) -> Tensor:
        p = self.points[self.assignment[env_ids], self.index[env_ids]]
        return start_frame_to_world(p, self.origin[env_ids], self.origin_yaw[env_ids])

    def first(self, env_ids: Tensor, base_pos_w: Tensor, base_yaw: Tensor) -> Tensor:
        self.index[env_ids] = 0
        self.origin[env_ids], self.origin_yaw[env_ids] = base_pos_w[:, :2], base_yaw
        self._done[env_ids] = False
        return self._goal(env_ids)

    def next(self, env_ids: Tensor, base_pos_w: Tensor, base_yaw: Tensor) -> Tensor:
        nxt = self.index[env_ids] + 1
        end = nxt >= self.lengths[self.assignment[env_ids]]
        if self.repeat:
            restart = env_ids[end]
            self.origin[restart], self.origin_yaw[restart] = base_pos_w[end, :2], base_yaw[end]
            nxt = torch.where(end, torch.zeros_like(nxt), nxt)
        else:
            self._done[env_ids[end]] = True
            nxt = torch.where(end, nxt - 1, nxt)
        self.index[env_ids] = nxt
        return self._goal(env_ids)

    def exhausted(self) -> Tensor:
        return self._done


# --- the task --------------------------------------------------------------------------


class NavigationTask:
    """Goals, rewards, terminations and observations of point-goal navigation."""

    def __init__(self, spec: NavigationTaskSpec, goals: GoalSource | None = None) -> None:
        self.spec = spec
        self.episode_length_s = spec.episode_length_s
        self.goals = goals if goals is not None else RingGoals(spec.goals)
        self.set_curriculum(0)

    def set_curriculum(self, iteration: int) -> None:
        """Grow the training goals' ring linearly with the PPO iteration (scripted goals have no curriculum)."""
        self.level = curriculum_level(iteration, self.spec.curriculum_iterations)
        if isinstance(self.goals, RingGoals):
            self.goals.level = self.level

    def bind(self, env: LocomotionEnv) -> None:
        self.env, self.sim = env, env.sim
        n, dev = env.num_envs, env.device
        self.goals.bind(n, dev, env.rng)
        self.goal_w = torch.zeros(n, 2, device=dev)  # current goal, world xy, m
        self.distance = torch.zeros(n, device=dev)  # planar distance to it after the last step, m
        self.goal_timer = torch.zeros(n, device=dev)  # s left for the current goal
        self.goals_reached = torch.zeros(n, dtype=torch.long, device=dev)  # this episode
        self.last_reached = torch.zeros(n, dtype=torch.bool, device=dev)  # reached in the last step
        self.last_progress = torch.zeros(n, device=dev)  # approach speed in the last step, m/s (clipped)
        self.torso = env.sim.robot.body_ids([g1.ANCHOR_BODY])[0]
        self.nominal = env.sim.robot.nominal_qpos

    def _set_goal(self, env_ids: Tensor, goal_w: Tensor, base_pos_w: Tensor) -> None:
        self.goal_w[env_ids] = goal_w
        self.distance[env_ids] = (goal_w - base_pos_w[:, :2]).norm(dim=-1)
        self.goal_timer[env_ids] = self.spec.goal_timeout_s or math.inf

    def reset(self, env_ids: Tensor) -> tuple[Tensor, Tensor]:
        n, dev = env_ids.numel(), self.env.device
        qpos = torch.as_tensor(self.nominal, dtype=torch.float32, device=dev).repeat(n, 1)
        # goals are placed from the start pose we hand the sim (it is applied after this call)
        self._set_goal(env_ids, self.goals.first(env_ids, qpos[:, :2], yaw(qpos[:, 3:7])), qpos[:, :2])
        self.goals_reached[env_ids] = 0
        return qpos, torch.zeros(n, self.sim.qvel.shape[1], device=dev)

    def advance(self) -> None:
        """Progress towards the current goal over the step just taken; a new goal where it was reached."""
        pos, quat = self.sim.qpos[:, :3], self.sim.qpos[:, 3:7]
        dist = (self.goal_w - pos[:, :2]).norm(dim=-1)
        s = self.spec
        self.last_progress = approach_speed(self.distance, dist, self.env.dt, s.rewards.progress_clip_mps)
        self.distance = dist
        self.last_reached = goal_reached(pos, self.goal_w, s.reach_radius_m) & ~self.goals.exhausted()
        self.goals_reached += self.last_reached.long()
        self.goal_timer -= self.env.dt
        due = (self.last_reached | (self.goal_timer <= 0)).nonzero().squeeze(-1)
        if due.numel():
            self._set_goal(due, self.goals.next(due, pos[due], yaw(quat[due])), pos[due])

    def fallen(self) -> Tensor:
        """(N,) bool, the shared fall definition on the torso."""
        return is_fallen(tilt_rad(quat_w=self.sim.body_quat_w[:, self.torso]))

    def terminated(self) -> Tensor:
        """Fallen. Also records this step's fall state, base position (N, 3) and base linear velocity
        (N, 3), world frame, for evaluation, before the env resets the fallen worlds."""
        self.last_fallen = self.fallen()
        self.last_base_pos_w = self.sim.qpos[:, :3].clone()
        self.last_lin_vel_w = self.sim.qvel[:, :3].clone()
        return self.last_fallen

    def truncated(self) -> Tensor:
        return torch.zeros_like(self.distance, dtype=torch.bool)

    def rewards(self) -> dict[str, Tensor]:
        w, dt = self.spec.rewards, self.env.dt
        g = projected_gravity(self.sim.qpos[:, 3:7])
        action_rate = (self.env.joint_action - self.env.prev_joint_action).square().sum(-1)
        return {
            "progress": w.progress * dt * self.last_progress,
            "reach": w.reach * self.last_reached.float(),
            "flat_orientation": w.flat_orientation * dt * g[:, :2].square().sum(-1),
            "action_rate": w.action_rate * dt * action_rate,
            "fall": w.fall * self.fallen().float(),
        }

    def command(self) -> Tensor:
        """(N, 3) [goal x, goal y, distance], heading frame, m (the `command` observation)."""
        return goal_command(goal_in_heading_frame(self.goal_w, self.sim.qpos[:, :2], self.sim.qpos[:, 3:7]))

    def observations(self, p_noisy: Tensor, p_clean: Tensor) -> dict[str, Tensor]:
        command = self.command()
        lin_b = rotate_inverse(self.sim.qpos[:, 3:7], self.sim.qvel[:, :3])
        critic = torch.cat((p_clean, command, lin_b, self.sim.qpos[:, 2:3], self.env.physics_params), -1)
        return {"command": command, "critic": critic}
