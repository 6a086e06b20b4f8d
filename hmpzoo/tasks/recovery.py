"""Fall-recovery velocity tracking (phase 3): track velocity commands through strong kicks; falls are not terminal.

Episodes start standing at the nominal pose, or (a share `fallen_start_share`, 30% by
default as in the paper) from a fallen pose:

- **reference fallen poses** (preferred): frames of the motion set's fall-and-get-up
  clips (`fall_clips`, a glob over clip names) in which the torso is tilted more than
  `fallen_tilt_deg` from vertical or the pelvis is below `fallen_max_height_m`; the
  start is the library's reference state init at such a frame (its pose, velocity and
  reset noise), moved to the origin in x, y.
- **lying fallback** (`lying_fallback: true`, used when the spec names no motion set or
  the set has no matching fall clip, e.g. the synthetic set): the nominal joint pose
  with the root pitched by +90 deg (on its front) or -90 deg (on its back), a random
  heading and up to 10 deg of roll about its long axis (towards its side), at rest,
  lowered so that its lowest collision geom is `lying_clearance_m` above the floor
  (computed once for the unrolled pose from the model's kinematics).
  It is a made-up pose, not a recorded fall; results of training on it say so in the
  task spec.

Kicks: at random intervals (`kick_interval_s`, the first after `first_kick_s`) the base
linear velocity changes by one of `kicks` (sagittal: along the pelvis heading, lateral:
across it, horizontal, sign at random), through `env.sim.kick`. This is the one place a
task acts on the simulator: a kick is part of this task's definition, not a training
randomization (it stays on in evaluation).

Rewards: the velocity-tracking terms of `hmpzoo.tasks.velocity` (same kernels), an
upright reward (shaped: (1 + cos tilt)/2 x min(1, pelvis height / nominal height)), a
bonus while upright (the shared `is_upright`), an action-rate penalty. `terminated()`
is always False; it records the fall and upright state (shared definitions, torso tilt)
of every step for evaluation.
"""

from __future__ import annotations

import fnmatch
import math
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import torch
from torch import Tensor

from hmpzoo.assets import g1
from hmpzoo.eval.metrics import is_fallen, is_upright, tilt_rad
from hmpzoo.tasks.config import CommandRange, RecoveryTaskSpec
from hmpzoo.tasks.curriculum import at_level, curriculum_level
from hmpzoo.tasks.velocity import base_velocity, lerp_commands, sample_commands, track_ang_vel, track_lin_vel
from hmpzoo.utils.quat import from_rpy, multiply, rotate_inverse, yaw

if TYPE_CHECKING:
    from hmpzoo.assets.robot import Robot
    from hmpzoo.envs.env import LocomotionEnv
    from hmpzoo.envs.random import Draws
    from hmpzoo.motion.library import MotionLibrary

AXES = ("sagittal", "lateral")


# --- pure term functions ---------------------------------------------------------------


def fallen_frame_mask(torso_quat_w: Tensor, pelvis_height_m: Tensor, tilt_limit_rad: float,
                      max_height_m: float) -> Tensor:  # fmt: skip
    """Frames whose torso tilt exceeds the limit or whose pelvis is low. (F, 4) w x y z, (F,) m -> (F,) bool."""
    return (tilt_rad(quat_w=torso_quat_w) > tilt_limit_rad) | (pelvis_height_m < max_height_m)


def kick_velocity(axis: Tensor, speed_mps: Tensor, sign: Tensor, base_yaw: Tensor) -> Tensor:
    """The dv (n, 6) for `Sim.kick` of a horizontal kick in the heading frame.

    axis (n,) long: 0 sagittal (along the heading), 1 lateral (to the left); speed_mps (n,);
    sign (n,) +/-1; base_yaw (n,) rad. -> [dv_x, dv_y, 0] world frame, zero angular part.
    """
    a = torch.where(axis == 0, base_yaw, base_yaw + 0.5 * math.pi)
    v = sign * speed_mps
    dv = torch.zeros(axis.numel(), 6, device=axis.device)
    dv[:, 0], dv[:, 1] = v * torch.cos(a), v * torch.sin(a)
    return dv


def upright_reward(torso_tilt_rad: Tensor, base_height_m: Tensor, nominal_height_m: float) -> Tensor:
    """Shaped uprightness in [0, 1]: (1 + cos tilt) / 2 * clamp(height / nominal, 0, 1). (N,), (N,) -> (N,)."""
    return 0.5 * (1.0 + torch.cos(torso_tilt_rad)) * (base_height_m / nominal_height_m).clamp(0.0, 1.0)


def lying_qpos(nominal_qpos: Tensor, face: Tensor, heading: Tensor, side_roll: Tensor, height_m: Tensor) -> Tensor:
    """The nominal joint pose lying on the floor: root pitched +90 deg (face = +1, on its front) or
    -90 deg (face = -1, on its back), turned by `heading` about the vertical (rad), rolled by `side_roll`
    (rad) about the pelvis z axis (the body's long axis, horizontal once lying).

    q = q_z(heading) q_y(face * 90 deg) q_z(side_roll). nominal_qpos (36,); face, heading, side_roll,
    height_m (n,) -> (n, 36); root at (0, 0, height_m).
    """
    zero = torch.zeros_like(heading)
    lie = from_rpy(zero, face.to(heading.dtype) * 0.5 * math.pi, heading)
    qpos = nominal_qpos.expand(face.numel(), -1).clone()
    qpos[:, 2] = height_m
    qpos[:, 3:7] = multiply(lie, from_rpy(zero, zero, side_roll))
    return qpos


def lowest_collision_point_m(model: mujoco.MjModel, qpos: np.ndarray) -> float:
    """Height of the lowest point of the robot's collision geoms at qpos (nq,), world frame, m.

    Exact for spheres, capsules, cylinders and boxes; other shapes use their bounding sphere.
    """
    data = mujoco.MjData(model)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    lowest = math.inf
    for g in range(model.ngeom):
        if model.geom_bodyid[g] == 0 or not (model.geom_contype[g] or model.geom_conaffinity[g]):
            continue
        z, size, axis_z = data.geom_xpos[g, 2], model.geom_size[g], data.geom_xmat[g].reshape(3, 3)[2]
        t = model.geom_type[g]
        if t == mujoco.mjtGeom.mjGEOM_SPHERE:
            low = z - size[0]
        elif t == mujoco.mjtGeom.mjGEOM_CAPSULE:
            low = z - abs(axis_z[2]) * size[1] - size[0]
        elif t == mujoco.mjtGeom.mjGEOM_CYLINDER:
            low = z - abs(axis_z[2]) * size[1] - size[0] * math.sqrt(max(0.0, 1.0 - axis_z[2] ** 2))
        elif t == mujoco.mjtGeom.mjGEOM_BOX:
            low = z - float(np.abs(axis_z) @ size)
        else:
            low = z - model.geom_rbound[g]
        lowest = min(lowest, float(low))
    return lowest


# --- fallen starts -----------------------------------------------------------------------


class FallenStarts:
    """Fallen start states: reference frames of fall clips, else (if allowed) the lying fallback."""

    def __init__(self, spec: RecoveryTaskSpec, robot: Robot, library: MotionLibrary | None,
                 device: torch.device | str) -> None:  # fmt: skip
        self.spec, self.lib, self.device = spec, library, torch.device(device)
        self.frames = self._reference_frames(robot) if library is not None else None
        self.source = "reference" if self.frames is not None else "lying"
        if self.frames is None and not spec.lying_fallback:
            where = "no motion set" if library is None else f"no fallen frames in clips {spec.fall_clips!r}"
            raise ValueError(f"recovery task: {where}, and lying_fallback is off")
        self.nominal = torch.as_tensor(robot.nominal_qpos, dtype=torch.float32, device=self.device)
        self.nv = robot.model.nv
        if self.source == "lying":
            self.lying_height = {}  # face (+1 front, -1 back) -> root height, m
            for face in (1, -1):
                q = lying_qpos(self.nominal.cpu(), torch.tensor([face]), torch.zeros(1), torch.zeros(1),
                               torch.zeros(1))[0].double().numpy()  # fmt: skip
                self.lying_height[face] = spec.lying_clearance_m - lowest_collision_point_m(robot.model, q)

    def _reference_frames(self, robot: Robot) -> Tensor | None:
        """(K, 2) long [clip, frame] of every fallen frame of the matching clips, or None."""
        lib = self.lib
        clips = [i for i, n in enumerate(lib.clip_names) if fnmatch.fnmatch(n, self.spec.fall_clips)]
        if not clips:
            return None
        torso, pelvis = robot.body_ids([g1.ANCHOR_BODY, g1.ROOT_BODY])
        out = []
        for c in clips:
            s, f = int(lib.clip_start[c]), int(lib.num_frames[c])
            tilt, low = math.radians(self.spec.fallen_tilt_deg), self.spec.fallen_max_height_m
            mask = fallen_frame_mask(lib.body_quat_w[s : s + f, torso], lib.body_pos_w[s : s + f, pelvis, 2], tilt, low)
            idx = mask.nonzero().squeeze(-1)
            out.append(torch.stack((torch.full_like(idx, c), idx), -1))
        frames = torch.cat(out)
        return frames if len(frames) else None

    def sample(self, draws: Draws) -> tuple[Tensor, Tensor]:
        """A fallen start state for each env of `draws`: qpos (n, 36), qvel (n, 35)."""
        n, dev = draws.n, self.device
        if self.frames is not None:
            pick = self.frames.to(dev)[draws.randint(len(self.frames))]
            qpos, qvel = self.lib.rsi(pick[:, 0], pick[:, 1], draws=draws)
            qpos = qpos.clone()
            qpos[:, :2] = 0.0
            return qpos, qvel
        u = draws.rand(3)
        face = torch.where(u[:, 0] < 0.5, 1, -1)
        heading = (2.0 * u[:, 1] - 1.0) * math.pi
        side_roll = (2.0 * u[:, 2] - 1.0) * math.radians(10.0)
        height = torch.where(face > 0, self.lying_height[1], self.lying_height[-1]).float()
        qpos = lying_qpos(self.nominal, face, heading, side_roll, height)
        return qpos, torch.zeros(n, self.nv, device=dev)


# --- the task --------------------------------------------------------------------------


class RecoveryTask:
    """Commands, fallen starts, kicks, rewards and (non-)terminations of fall-recovery velocity tracking."""

    def __init__(self, spec: RecoveryTaskSpec, library: MotionLibrary | None = None) -> None:
        self.spec, self.lib = spec, library
        self.episode_length_s = spec.episode_length_s
        self.level = curriculum_level(0, spec.curriculum_iterations)

    def set_curriculum(self, iteration: int) -> None:
        """Widen the commands and strengthen the kicks linearly with the PPO iteration."""
        self.level = curriculum_level(iteration, self.spec.curriculum_iterations)

    def command_range(self) -> CommandRange:
        return lerp_commands(self.spec.initial_commands, self.spec.commands, self.level)

    def kick_scale(self) -> float:
        return at_level(self.spec.initial_kick_scale, 1.0, self.level)

    @classmethod
    def from_spec(cls, spec: RecoveryTaskSpec, robot: Robot, device: torch.device | str = "cpu") -> RecoveryTask:
        """The task with its motion set (if the spec names one) loaded on `device`."""
        from hmpzoo.motion.library import MotionLibrary

        lib = MotionLibrary.from_spec(spec.motions, robot, device=device) if spec.motions is not None else None
        return cls(spec, lib)

    def bind(self, env: LocomotionEnv) -> None:
        self.env, self.sim = env, env.sim
        n, dev = env.num_envs, env.device
        robot = env.sim.robot
        self.torso = robot.body_ids([g1.ANCHOR_BODY])[0]
        self.nominal = torch.as_tensor(robot.nominal_qpos, dtype=torch.float32, device=dev)
        self.starts = FallenStarts(self.spec, robot, self.lib, dev) if self.spec.fallen_start_share > 0 else None
        self.command = torch.zeros(n, 3, device=dev)
        self.command_timer = torch.zeros(n, device=dev)
        self.kick_timer = torch.zeros(n, device=dev)
        self.kick_count = torch.zeros(n, dtype=torch.long, device=dev)
        self.started_fallen = torch.zeros(n, dtype=torch.bool, device=dev)
        self.last_kicked = torch.zeros(n, dtype=torch.bool, device=dev)
        self.kick_axis = torch.tensor([AXES.index(k.axis) for k in self.spec.kicks], dtype=torch.long, device=dev)
        self.kick_speed = torch.tensor([k.speed_mps for k in self.spec.kicks], device=dev)

    def resample(self, env_ids: Tensor) -> None:
        s = self.spec
        self.command[env_ids] = sample_commands(self.command_range(), s.standing_share, self.env.rng.draws(env_ids))
        self.command_timer[env_ids] = s.resample_s

    def reset(self, env_ids: Tensor) -> tuple[Tensor, Tensor]:
        n, dev = env_ids.numel(), self.env.device
        self.resample(env_ids)
        draws = self.env.rng.draws(env_ids)
        self.kick_timer[env_ids] = draws.uniform(*self.spec.first_kick_s)
        self.kick_count[env_ids] = 0
        qpos = self.nominal.repeat(n, 1)
        qvel = torch.zeros(n, self.sim.qvel.shape[1], device=dev)
        fallen = torch.zeros(n, dtype=torch.bool, device=dev)
        if self.starts is not None:
            fallen = draws.bernoulli(self.spec.fallen_start_share)
            if fallen.any():
                qpos[fallen], qvel[fallen] = self.starts.sample(draws.subset(fallen))
        self.started_fallen[env_ids] = fallen
        return qpos, qvel

    def advance(self) -> None:
        """Resample due commands; kick the envs whose kick is due (through env.sim.kick)."""
        dt = self.env.dt
        self.command_timer -= dt
        due = (self.command_timer <= 0.5 * dt).nonzero().squeeze(-1)  # half a step: no float drift
        if due.numel():
            self.resample(due)
        self.kick_timer -= dt
        kick = self.kick_timer <= 0.5 * dt
        self.last_kicked = kick & (len(self.spec.kicks) > 0)
        ids = self.last_kicked.nonzero().squeeze(-1)
        if ids.numel():
            self._kick(ids)
        if kick.any():
            k = kick.nonzero().squeeze(-1)
            self.kick_timer[k] += self.env.rng.draws(k).uniform(*self.spec.kick_interval_s)

    def _kick(self, ids: Tensor) -> None:
        draws = self.env.rng.draws(ids)
        if self.spec.kick_choice == "alternate":
            which = self.kick_count[ids] % len(self.spec.kicks)
        else:
            which = draws.randint(len(self.spec.kicks))
        sign = torch.where(draws.bernoulli(0.5), -1.0, 1.0)
        speed = self.kick_speed[which] * self.kick_scale()
        dv = kick_velocity(self.kick_axis[which], speed, sign, yaw(self.sim.qpos[ids, 3:7]))
        self.kick_count[ids] += 1
        self.sim.kick(ids, dv)

    def torso_tilt(self) -> Tensor:
        """(N,) rad, torso tilt from vertical."""
        return tilt_rad(quat_w=self.sim.body_quat_w[:, self.torso])

    def terminated(self) -> Tensor:
        """Never (falls are not terminal). Records this step's fallen (N,) and upright (N,) flags (shared
        definitions), base velocity (planar (N, 2) base frame, yaw rate (N,)) and kicks for evaluation."""
        tilt = self.torso_tilt()
        self.last_fallen = is_fallen(tilt)
        self.last_upright = is_upright(tilt, self.sim.qpos[:, 2])
        self.last_velocity = base_velocity(self.sim.qpos, self.sim.qvel)
        return torch.zeros_like(self.last_fallen)

    def truncated(self) -> Tensor:
        return torch.zeros_like(self.kick_timer, dtype=torch.bool)

    def rewards(self) -> dict[str, Tensor]:
        w, dt = self.spec.rewards, self.env.dt
        lin_b, yaw_rate = base_velocity(self.sim.qpos, self.sim.qvel)
        tilt, height = self.torso_tilt(), self.sim.qpos[:, 2]
        action_rate = (self.env.joint_action - self.env.prev_joint_action).square().sum(-1)
        return {
            "track_lin_vel": w.track_lin_vel * dt * track_lin_vel(self.command, lin_b, w.lin_vel_std),
            "track_ang_vel": w.track_ang_vel * dt * track_ang_vel(self.command, yaw_rate, w.ang_vel_std),
            "upright": w.upright * dt * upright_reward(tilt, height, g1.NOMINAL_BASE_HEIGHT),
            "standing": w.standing * dt * is_upright(tilt, height).float(),
            "action_rate": w.action_rate * dt * action_rate,
        }

    def observations(self, p_noisy: Tensor, p_clean: Tensor) -> dict[str, Tensor]:
        lin_b = rotate_inverse(self.sim.qpos[:, 3:7], self.sim.qvel[:, :3])
        critic = torch.cat((p_clean, self.command, lin_b, self.sim.qpos[:, 2:3], self.env.physics_params), -1)
        return {"command": self.command, "critic": critic}
