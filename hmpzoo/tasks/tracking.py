"""Motion tracking (phase 1): follow a reference clip from the motion library.

Rewards follow mjlab's tracking task, exp(-err / std^2) per term; the reference is
re-anchored to the robot (heading and planar position of the anchor body) before
body-level errors are taken, so that drift of the whole body is not punished
twice. All functions are pure and batched over envs.

Timing, as in mjlab: after the physics step the reference advances to frame f, the rewards
score the robot against frame f, and the observations show frame f + 1 (clamped to the clip),
the frame the next step is scored against: the policy sees its target, not the frame it just
reached. `TASK_VERSION` counts changes of what the task computes; a training run refuses to
resume across one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.tasks.config import TrackingTaskSpec
from hmpzoo.utils.quat import (
    angle_between,
    conjugate,
    multiply,
    projected_gravity,
    rotate,
    rotate_inverse,
    to_6d,
    yaw_quat,
)

if TYPE_CHECKING:
    from hmpzoo.envs.env import LocomotionEnv
    from hmpzoo.motion.library import MotionLibrary


TASK_VERSION = 2  # 2: observations show the next scored frame; the critic sees the global torso drift


# --- pure term functions ---------------------------------------------------------------


def reanchor(ref_pos: Tensor, ref_quat: Tensor, ref_anchor: int, robot_anchor_pos: Tensor, robot_anchor_quat: Tensor):
    """Move the reference so its anchor has the robot's heading and planar position.

    ref_pos (N, B, 3), ref_quat (N, B, 4) world; robot_anchor_pos (N, 3), robot_anchor_quat (N, 4).
    Returns re-anchored positions (N, B, 3) and orientations (N, B, 4); anchor height stays the reference's.
    """
    ref_anchor_pos, ref_anchor_quat = ref_pos[:, ref_anchor], ref_quat[:, ref_anchor]
    delta = yaw_quat(multiply(robot_anchor_quat, conjugate(ref_anchor_quat)))  # (N, 4)
    origin = torch.cat((robot_anchor_pos[:, :2], ref_anchor_pos[:, 2:]), -1)
    d = delta.unsqueeze(1).expand_as(ref_quat)
    pos = origin.unsqueeze(1) + rotate(d, ref_pos - ref_anchor_pos.unsqueeze(1))
    return pos, multiply(d, ref_quat)


def exp_kernel(sq_err: Tensor, std: float) -> Tensor:
    """exp(-err / std^2), err (N,)."""
    return torch.exp(-sq_err / std**2)


def mean_sq_pos_error(a: Tensor, b: Tensor) -> Tensor:
    """(N, B, 3) x2 -> (N,) mean over bodies of squared distance."""
    return (a - b).square().sum(-1).mean(-1)


def mean_sq_angle_error(a: Tensor, b: Tensor) -> Tensor:
    """(N, B, 4) x2 -> (N,) mean over bodies of squared geodesic angle."""
    return angle_between(a, b).square().mean(-1)


def joint_limit_violation(q: Tensor, limits: Tensor) -> Tensor:
    """Sum over joints of how far q (N, 29) lies outside soft limits (29, 2): (N,) rad."""
    return ((limits[:, 0] - q).clamp(min=0) + (q - limits[:, 1]).clamp(min=0)).sum(-1)


class TrackingTask:
    """Observations, rewards and terminations of motion tracking. Bound to one env."""

    version = TASK_VERSION

    def __init__(self, spec: TrackingTaskSpec, library: MotionLibrary) -> None:
        self.spec, self.lib = spec, library
        self.episode_length_s = spec.episode_length_s

    def bind(self, env: LocomotionEnv) -> None:
        self.env, self.sim = env, env.sim
        robot, dev, n = env.sim.robot, env.device, env.num_envs
        self.tracked = torch.tensor(robot.body_ids(g1.TRACKED_BODIES), device=dev)
        self.anchor = robot.body_ids([g1.ANCHOR_BODY])[0]
        self.anchor_in_tracked = g1.TRACKED_BODIES.index(g1.ANCHOR_BODY)
        self.ee_in_tracked = torch.tensor([g1.TRACKED_BODIES.index(b) for b in g1.END_EFFECTOR_BODIES], device=dev)
        self.limits = torch.tensor(robot.soft_joint_limits, dtype=torch.float32, device=dev)
        self.clip = torch.zeros(n, dtype=torch.long, device=dev)
        self.frame = torch.zeros(n, dtype=torch.long, device=dev)
        self._failed = torch.zeros(n, dtype=torch.bool, device=dev)
        self._ref = self._target = None

    # --- episodes --------------------------------------------------------------------
    def reset(self, env_ids: Tensor) -> tuple[Tensor, Tensor]:
        self.lib.update_failures(self.clip[env_ids], self.frame[env_ids], self._failed[env_ids])
        draws = self.env.rng.draws(env_ids)
        clip, frame = self.lib.sample(draws)
        self.clip[env_ids], self.frame[env_ids] = clip, frame
        self._ref = self._target = None
        return self.lib.rsi(clip, frame, draws=draws)

    def log_stats(self) -> dict[str, float]:
        """Columns of the training log: how adaptive sampling spreads the starts (`BinSampler.log_stats`)."""
        return self.lib.sampler.log_stats()

    def state_dict(self) -> dict[str, Tensor]:
        """What a resumed training run carries over: the adaptive sampler's EMAs (`BinSampler.state_dict`)."""
        return self.lib.sampler.state_dict()

    def load_state_dict(self, state: dict[str, Tensor]) -> None:
        self.lib.sampler.load_state_dict(state)

    def advance(self) -> None:
        self.frame = self._next_frame()
        if self.lib.sampler.spec.enabled:
            self.lib.observe(self.clip, self.frame)  # where the envs spend this step, for the failure rates
        self._ref, self._target = self._target, None  # the frame observed last is the frame scored now

    def _next_frame(self) -> Tensor:
        return torch.minimum(self.frame + 1, self.lib.num_frames[self.clip] - 1)

    @property
    def ref(self):
        """The reference state at the current frame of every env, the one rewards score (cached per step)."""
        if self._ref is None:
            self._ref = self.lib.state(self.clip, self.frame)
        return self._ref

    @property
    def target(self):
        """The reference state at the next frame, the one observations show (cached per step)."""
        if self._target is None:
            self._target = self.lib.state(self.clip, self._next_frame())
        return self._target

    # --- rewards and terminations ----------------------------------------------------
    def rewards(self) -> dict[str, Tensor]:
        sim, ref, dt, w = self.sim, self.ref, self.env.dt, self.spec.rewards
        t = self.tracked
        robot_pos, robot_quat = sim.body_pos_w[:, t], sim.body_quat_w[:, t]
        ref_pos, ref_quat = ref.body_pos_w[:, t], ref.body_quat_w[:, t]
        a = self.anchor_in_tracked
        rel_pos, rel_quat = reanchor(ref_pos, ref_quat, a, robot_pos[:, a], robot_quat[:, a])
        err = {
            "anchor_pos": (ref_pos[:, a] - robot_pos[:, a]).square().sum(-1),
            "anchor_ori": angle_between(ref_quat[:, a], robot_quat[:, a]).square(),
            "body_pos": mean_sq_pos_error(rel_pos, robot_pos),
            "body_ori": mean_sq_angle_error(rel_quat, robot_quat),
            "body_lin_vel": mean_sq_pos_error(ref.body_lin_vel_w[:, t], sim.body_lin_vel_w[:, t]),
            "body_ang_vel": mean_sq_pos_error(ref.body_ang_vel_w[:, t], sim.body_ang_vel_w[:, t]),
        }
        penalty = {
            "action_rate": (self.env.joint_action - self.env.prev_joint_action).square().sum(-1),
            "joint_limits": joint_limit_violation(sim.qpos[:, 7:], self.limits),
            "self_collision": sim.self_contact.float(),
        }
        out = {}
        for name, term in w.items():
            if name in err:
                value = exp_kernel(err[name], term.std if term.std is not None else 1.0)
            elif name in penalty:
                value = penalty[name]
            else:
                raise KeyError(f"tracking task has no reward term {name!r} (known: {', '.join([*err, *penalty])})")
            out[name] = term.weight * dt * value
        self._rel_pos = rel_pos
        return out

    def terminated(self) -> Tensor:
        sim, ref, s, a = self.sim, self.ref, self.spec, self.anchor_in_tracked
        t = self.tracked
        robot_pos, robot_quat = sim.body_pos_w[:, t], sim.body_quat_w[:, t]
        height = (ref.body_pos_w[:, self.anchor, 2] - robot_pos[:, a, 2]).abs() > s.anchor_height_limit
        g_ref = projected_gravity(ref.body_quat_w[:, self.anchor])[:, 2]
        gravity = (g_ref - projected_gravity(robot_quat[:, a])[:, 2]).abs() > s.gravity_z_limit
        ee = self.ee_in_tracked
        ee_err = (self._rel_pos[:, ee, 2] - robot_pos[:, ee, 2]).abs() > s.end_effector_height_limit
        self._failed = height | gravity | ee_err.any(-1)
        # what evaluation scores at this step, before the env resets the finished envs
        self.last_terminated = self._failed
        self.last_scored = (robot_pos, robot_quat, ref.body_pos_w[:, t], ref.body_quat_w[:, t], sim.qpos[:, 7:],
                            ref.joint_pos)  # fmt: skip
        return self._failed

    def truncated(self) -> Tensor:
        return self.frame >= self.lib.num_frames[self.clip] - 1

    # --- observations ----------------------------------------------------------------
    def observations(self, p_noisy: Tensor, p_clean: Tensor) -> dict[str, Tensor]:
        """Actor: `command` m (N, 64) of the target frame. Critic (N, 262): p_clean (93), m (64), base linear
        velocity (3, base frame), base height (1), torso vs re-anchored target torso (4, quaternion: roll and
        pitch), target torso position and orientation in the torso frame (3 + 6: the global drift that the
        anchor rewards score), the 14 tracked bodies of the robot and of the re-anchored target in the torso
        frame (42 + 42), physical parameters (4)."""
        sim, tgt, t, a = self.sim, self.target, self.tracked, self.anchor_in_tracked
        anchor_pos, anchor_quat = sim.body_pos_w[:, self.anchor], sim.body_quat_w[:, self.anchor]
        q = anchor_quat.unsqueeze(1).expand(-1, len(t), -1)
        body_b = rotate_inverse(q, sim.body_pos_w[:, t] - anchor_pos.unsqueeze(1)).flatten(1)
        rel_pos, rel_quat = reanchor(tgt.body_pos_w[:, t], tgt.body_quat_w[:, t], a, anchor_pos, anchor_quat)
        ref_b = rotate_inverse(q, rel_pos - anchor_pos.unsqueeze(1)).flatten(1)
        ori_err = multiply(conjugate(anchor_quat), rel_quat[:, a])
        drift_pos = rotate_inverse(anchor_quat, tgt.body_pos_w[:, self.anchor] - anchor_pos)
        drift_ori = to_6d(multiply(conjugate(anchor_quat), tgt.body_quat_w[:, self.anchor]))
        critic = torch.cat(
            (
                p_clean,
                tgt.command,
                rotate_inverse(sim.qpos[:, 3:7], sim.qvel[:, :3]),  # base linear velocity, base frame
                sim.qpos[:, 2:3],
                ori_err,
                drift_pos,
                drift_ori,
                body_b,
                ref_b,
                self.env.physics_params,
            ),
            -1,
        )
        return {"command": tgt.command, "critic": critic}
