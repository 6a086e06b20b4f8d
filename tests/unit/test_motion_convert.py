"""Clip conversion: CSV round trip, resampling of an analytic trajectory, FK, refusals."""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
from typer.testing import CliRunner

from hmpzoo.assets import g1
from hmpzoo.assets.config import RobotSpec
from hmpzoo.assets.robot import Robot
from hmpzoo.motion import convert, formats
from hmpzoo.motion.clip import Clip, MotionError, kinematics_hash
from hmpzoo.motion.convert import RootTrajectory
from hmpzoo.sim.config import SimSpec

OMEGA = 0.7  # rad/s, constant yaw rate of the analytic trajectory
FREQ = 0.5  # Hz of the joint sinusoids
AMP = 0.3  # rad


def analytic(t: np.ndarray) -> dict[str, np.ndarray]:
    """Root moving at 0.3 m/s in x with a sway in y, turning at OMEGA about z; sinusoid joints."""
    phase = np.arange(g1.NUM_JOINTS) * 0.2
    w = 2 * math.pi * FREQ
    return {
        "root_pos": np.stack([0.3 * t, 0.1 * np.sin(t), np.full_like(t, 0.75)], -1),
        "root_quat": np.stack([np.cos(OMEGA * t / 2), 0 * t, 0 * t, np.sin(OMEGA * t / 2)], -1),
        "joint_pos": AMP * np.sin(w * t[:, None] + phase) + np.asarray(g1.NOMINAL_JOINT_POS),
        "joint_vel": AMP * w * np.cos(w * t[:, None] + phase),
        "root_vel": np.stack([np.full_like(t, 0.3), 0.1 * np.cos(t), 0 * t], -1),
    }


def traj_at(fps: float, duration: float, name: str = "analytic") -> RootTrajectory:
    t = np.arange(int(round(duration * fps)) + 1) / fps
    a = analytic(t)
    return RootTrajectory(name, fps, a["root_pos"], a["root_quat"], a["joint_pos"])


def test_resampling_30_to_50_hz_matches_the_analytic_trajectory(robot: Robot) -> None:
    clip = convert.to_clip(traj_at(30.0, 3.0), robot, fps=50.0)
    assert clip.num_frames == 151 and clip.fps == 50.0
    t = np.arange(151) / 50.0
    a = analytic(t)
    # lerp of the joints: error below AMP * (2 pi f)^2 * h^2 / 8 with h = 1/30 s (4.1e-4 rad)
    bound = AMP * (2 * math.pi * FREQ) ** 2 / 30.0**2 / 8
    assert np.abs(clip.joint_pos - a["joint_pos"]).max() <= bound + 1e-6
    # slerp of a constant-rate rotation is exact; FK puts the pelvis (root body) at the root
    np.testing.assert_allclose(clip.body_quat_w[:, 0], a["root_quat"], atol=1e-6)
    np.testing.assert_allclose(clip.body_pos_w[:, 0, 0], a["root_pos"][:, 0], atol=1e-6)
    np.testing.assert_allclose(clip.body_pos_w[:, 0, 1], a["root_pos"][:, 1], atol=1e-4)
    # finite-difference angular velocity of a constant-rate rotation: exact, also at the ends
    np.testing.assert_allclose(clip.body_ang_vel_w[:, 0], np.tile([0, 0, OMEGA], (151, 1)), atol=1e-5)
    # linear velocity: exact along x (linear motion), close along y
    np.testing.assert_allclose(clip.body_lin_vel_w[:, 0, 0], 0.3, atol=1e-5)
    np.testing.assert_allclose(clip.body_lin_vel_w[:, 0, 1], a["root_vel"][:, 1], atol=3e-3)
    # joint velocity: slopes of the lerped signal differ from the derivative by at most
    # |q''| h_src / 2 = AMP w^2 / 30 / 2 (0.049 rad/s)
    assert np.abs(clip.joint_vel - a["joint_vel"]).max() < AMP * (2 * math.pi * FREQ) ** 2 / 30.0 / 2
    assert np.abs(clip.joint_vel - a["joint_vel"]).mean() < 0.01


def test_finite_differences_are_second_order() -> None:
    t = np.arange(101) / 50.0
    x = np.sin(3 * t)[:, None]
    err = np.abs(convert.finite_difference(x, 1 / 50.0)[:, 0] - 3 * np.cos(3 * t))
    assert err[1:-1].max() < 27 * (1 / 50.0) ** 2 / 6 * 1.01  # central: |x'''| h^2 / 6
    assert err.max() < 27 * (1 / 50.0) ** 2 / 3 * 1.01  # one-sided second order at the ends: |x'''| h^2 / 3


def test_body_velocities_agree_with_mujoco_jacobians(robot: Robot) -> None:
    """Finite-difference body velocities (world frame) match MuJoCo's at qvel from the clip."""
    clip = convert.to_clip(traj_at(50.0, 2.0), robot, fps=50.0)
    m, d = robot.model, mujoco.MjData(robot.model)
    res = np.zeros(6)
    for k in (10, 50, 90):
        d.qpos[:] = robot.nominal_qpos
        d.qpos[0:3], d.qpos[3:7] = clip.body_pos_w[k, 0], clip.body_quat_w[k, 0]
        d.qpos[robot.joint_qpos_adr] = clip.joint_pos[k]
        q = clip.body_quat_w[k, 0].astype(np.float64)
        w_b = np.zeros(3)
        mujoco.mju_rotVecQuat(w_b, clip.body_ang_vel_w[k, 0].astype(np.float64), q * [1, -1, -1, -1])
        d.qvel[0:3], d.qvel[3:6] = clip.body_lin_vel_w[k, 0], w_b  # free joint: angular part in base frame
        d.qvel[robot.joint_dof_adr] = clip.joint_vel[k]
        mujoco.mj_forward(m, d)
        for b in range(1, m.nbody):
            mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, b, res, 0)  # body origin: [ang, lin], world
            np.testing.assert_allclose(res[:3], clip.body_ang_vel_w[k, b - 1], atol=0.02)
            np.testing.assert_allclose(res[3:], clip.body_lin_vel_w[k, b - 1], atol=0.02)


def test_csv_round_trip(robot: Robot, tmp_path: Path) -> None:
    traj = traj_at(30.0, 1.0, name="walk9_subject9")
    path = formats.write_lafan1_csv(traj, tmp_path / "g1" / "walk9_subject9.csv")
    rows = np.loadtxt(path, delimiter=",")
    assert rows.shape == (31, 36)
    np.testing.assert_array_equal(rows[:, 6], traj.root_quat[:, 0])  # w is the 7th column (x y z w)
    np.testing.assert_array_equal(rows[:, 5], traj.root_quat[:, 3])
    back = formats.read_lafan1_csv(path, fps=30.0)
    assert back.name == "walk9_subject9" and back.fps == 30.0
    for k in ("root_pos", "root_quat", "joint_pos"):
        np.testing.assert_array_equal(getattr(back, k), getattr(traj, k))
    # converted clip -> npz -> clip keeps everything
    clip = convert.to_clip(back, robot, fps=50.0, source="lafan1_csv:test", license="test")
    loaded = Clip.load(clip.save(tmp_path / "c.npz"))
    assert (loaded.name, loaded.fps, loaded.source, loaded.license, loaded.synthetic) == (
        "walk9_subject9", 50.0, "lafan1_csv:test", "test", False,
    )  # fmt: skip
    assert loaded.body_names == robot.body_names and loaded.joint_names == g1.JOINT_NAMES
    assert loaded.robot_hash == kinematics_hash(robot.model)
    np.testing.assert_allclose(loaded.body_pos_w, clip.body_pos_w, atol=1e-6)
    loaded.check_robot(robot)


def test_cli_convert_csv(robot: Robot, tmp_path: Path) -> None:
    from hmpzoo.cli.app import app

    src = formats.write_lafan1_csv(traj_at(30.0, 1.0, name="run1"), tmp_path / "run1.csv")
    res = CliRunner().invoke(app, ["motion", "convert", str(src), "-o", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    clip = Clip.load(tmp_path / "out" / "run1.npz")
    assert clip.num_frames == 51 and clip.fps == 50.0


def test_csv_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.csv"
    bad.write_text("1,2,3\n4,5,6\n")
    with pytest.raises(MotionError, match="3 columns, expected 36"):
        formats.read_lafan1_csv(bad)
    # a quaternion that is not unit (e.g. columns shifted) is refused
    rows = np.zeros((3, 36))
    rows[:, 6] = 2.0
    np.savetxt(bad, rows, delimiter=",")
    with pytest.raises(MotionError, match="not unit"):
        formats.read_lafan1_csv(bad)


def mjlab_arrays(clip: Clip) -> dict[str, np.ndarray]:
    keys = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")
    return {"fps": np.array([clip.fps])} | {k: getattr(clip, k) for k in keys}


def test_mjlab_layout_kept_checked_and_refused(robot: Robot, tmp_path: Path) -> None:
    clip = convert.to_clip(traj_at(50.0, 1.0), robot, fps=50.0)
    arrays = mjlab_arrays(clip)
    kept = convert.from_mjlab_arrays("x", arrays, robot)
    np.testing.assert_array_equal(kept.body_lin_vel_w, clip.body_lin_vel_w.astype(np.float32))
    # another rate is resampled from root + joints
    arrays30 = mjlab_arrays(convert.to_clip(traj_at(30.0, 1.0), robot, fps=30.0))
    assert convert.from_mjlab_arrays("x", arrays30, robot).num_frames == 51
    # bodies in another order: forward kinematics cannot reproduce them
    perm = np.arange(30)
    perm[[4, 10]] = perm[[10, 4]]
    swapped = arrays | {k: arrays[k][:, perm] for k in arrays if k.startswith("body_")}
    with pytest.raises(MotionError, match="forward kinematics misses"):
        convert.from_mjlab_arrays("x", swapped, robot)
    # 33 bodies: another model
    extra = arrays | {"body_pos_w": np.zeros((51, 33, 3))}
    with pytest.raises(MotionError, match="bodies of another model"):
        convert.from_mjlab_arrays("x", extra, robot)
    # names stored in the file are checked
    names = list(robot.body_names)
    names[1], names[2] = names[2], names[1]
    with pytest.raises(MotionError, match="body names"):
        convert.from_mjlab_arrays("x", arrays, robot, body_names=tuple(names))


def test_minimal_npz_layout_is_completed_by_fk(robot: Robot, tmp_path: Path) -> None:
    tr = traj_at(30.0, 1.0)
    np.savez(tmp_path / "m.npz", fps=30.0, root_pos=tr.root_pos, root_quat=tr.root_quat, joint_pos=tr.joint_pos)
    layout, arrays = formats.read_npz(tmp_path / "m.npz")
    assert layout == "minimal"
    clip = convert.to_clip(formats.minimal_to_trajectory("m", arrays), robot)
    ref = convert.to_clip(tr, robot)
    np.testing.assert_allclose(clip.body_pos_w, ref.body_pos_w)
    np.savez(tmp_path / "bad.npz", fps=30.0, root_pos=tr.root_pos)
    with pytest.raises(MotionError, match="neither mjlab's layout"):
        formats.read_npz(tmp_path / "bad.npz")


def test_clip_refuses_another_robot(robot: Robot) -> None:
    clip = convert.to_clip(traj_at(50.0, 0.2), robot)
    names = list(clip.body_names)
    names[0], names[1] = names[1], names[0]
    from dataclasses import replace

    with pytest.raises(MotionError, match="body names/order differ"):
        replace(clip, body_names=tuple(names)).check_robot(robot)
    with pytest.raises(MotionError, match="joint names/order differ"):
        replace(clip, joint_names=tuple(reversed(clip.joint_names))).check_robot(robot)
    with pytest.raises(MotionError, match="converted for robot model deadbeef"):
        replace(clip, robot_hash="deadbeef").check_robot(robot)
    # the kinematics hash ignores solver options and meshes, and sees a moved body
    assert kinematics_hash(Robot.build(RobotSpec(physics_only=False), SimSpec(timestep=0.002)).model) == (
        kinematics_hash(robot.model)
    )
    spec = mujoco.MjSpec.from_string(robot.xml)
    spec.body("left_knee_link").pos = spec.body("left_knee_link").pos + [0.0, 0.0, 0.01]
    assert kinematics_hash(spec.compile()) != kinematics_hash(robot.model)
