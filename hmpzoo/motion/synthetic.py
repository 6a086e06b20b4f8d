"""Synthetic G1 clips for tests and CPU smoke runs: smooth, plausible walking, *not* motion capture.

Each clip ramps from standing to a forward speed v while turning at a constant
rate; legs swing with a gait phase whose frequency grows with speed, arms swing
opposite, the pelvis bobs and sways. The root height is then shifted so that the
lower foot touches the same height as in the nominal pose. Every clip made here
carries `synthetic=True` and the source "synthetic", and every table says so.
"""

from __future__ import annotations

import numpy as np

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot
from hmpzoo.motion.config import SyntheticSource
from hmpzoo.motion.convert import RootTrajectory, forward_kinematics

_J = {n: i for i, n in enumerate(g1.JOINT_NAMES)}


def synthetic_trajectory(
    robot: Robot, name: str, *, speed: float, yaw_rate: float, duration_s: float, fps: float, phase0: float = 0.0
) -> RootTrajectory:
    """One synthetic walk: (T, 3) root position, (T, 4) w x y z root orientation, (T, 29) joints at `fps`."""
    t = np.arange(int(np.floor(duration_s * fps + 1e-9)) + 1) / fps
    ramp = np.clip(t / 1.0, 0.0, 1.0)
    ramp = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep over the first second
    v = speed * ramp
    step_hz = 0.8 + 0.5 * min(abs(speed), 2.0)
    amp = 0.15 + 0.25 * min(abs(speed), 1.5) / 1.5  # hip swing, rad
    phase = phase0 + 2.0 * np.pi * step_hz * t
    yaw = yaw_rate * t
    dt = 1.0 / fps
    vx, vy = v * np.cos(yaw), v * np.sin(yaw)
    x = np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * dt)])
    y = np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * dt)])
    z = g1.NOMINAL_BASE_HEIGHT - 0.015 * (1.0 - np.cos(2.0 * phase)) * ramp
    roll = 0.03 * np.sin(phase) * ramp
    pitch = 0.04 * v  # lean into the direction of travel, rad per m/s
    hr, hp, hy = 0.5 * roll, 0.5 * pitch, 0.5 * yaw
    cr, sr, cp, sp, cy, sy = np.cos(hr), np.sin(hr), np.cos(hp), np.sin(hp), np.cos(hy), np.sin(hy)
    quat = np.stack(
        [cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy], axis=-1,
    )  # fmt: skip
    q = np.tile(np.asarray(g1.NOMINAL_JOINT_POS), (len(t), 1))
    for side, sgn in (("left", 1.0), ("right", -1.0)):
        s = np.sin(phase) * sgn
        lift = 0.5 * (1.0 + np.sin(phase + sgn * np.pi / 2.0))  # smooth 0..1, peaks during swing
        swing = amp * ramp + 0.05
        q[:, _J[f"{side}_hip_pitch_joint"]] += -swing * s
        q[:, _J[f"{side}_knee_joint"]] += 1.4 * swing * lift
        q[:, _J[f"{side}_ankle_pitch_joint"]] += -0.7 * swing * lift + 0.3 * swing * s
        q[:, _J[f"{side}_hip_roll_joint"]] += -roll
        q[:, _J[f"{side}_shoulder_pitch_joint"]] += 0.8 * swing * s
        q[:, _J[f"{side}_elbow_joint"]] += 0.2 * swing * (1.0 + s)
    q[:, _J["waist_yaw_joint"]] += 0.1 * amp * ramp * np.sin(phase)
    root_pos = np.stack([x, y, z], axis=-1)
    # put the lower foot at the height it has in the nominal pose
    feet = robot.body_ids(list(g1.FOOT_BODIES))
    pos, _ = forward_kinematics(robot, root_pos, quat, q)
    nominal, _ = forward_kinematics(
        robot, np.array([[0.0, 0.0, g1.NOMINAL_BASE_HEIGHT]]), np.array([[1.0, 0, 0, 0]]),
        np.asarray(g1.NOMINAL_JOINT_POS)[None],
    )  # fmt: skip
    root_pos[:, 2] += nominal[0, feet, 2].min() - pos[:, feet, 2].min(axis=1)
    return RootTrajectory(name, float(fps), root_pos, quat, q)


def synthetic_set(robot: Robot, spec: SyntheticSource) -> list[RootTrajectory]:
    """`spec.num_clips` synthetic walks with speeds and turning rates drawn from the spec's ranges."""
    rng = np.random.default_rng(spec.seed)
    out = []
    for i in range(spec.num_clips):
        v = float(rng.uniform(*spec.speed))
        w = float(rng.uniform(*spec.yaw_rate))
        out.append(
            synthetic_trajectory(
                robot,
                f"synthetic_{i:02d}",
                speed=v,
                yaw_rate=w,
                duration_s=spec.duration_s,
                fps=spec.source_fps,
                phase0=float(rng.uniform(0, 2 * np.pi)),
            )  # fmt: skip
        )
    return out
