"""Conversion of root + joint trajectories to 50 Hz clips: resampling, forward kinematics, velocities.

Pipeline (the one mjlab uses for LaFAN1): resample the root position and the
joints by linear interpolation and the root orientation by slerp onto the
target rate, run MuJoCo forward kinematics on the G1 model for all 30 bodies,
and take velocities by finite differences (central inside, second-order
one-sided at the ends; angular velocity from neighbouring orientations).
Math runs in float64; clips are stored as float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import torch

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot
from hmpzoo.motion.clip import Clip, MotionError, kinematics_hash
from hmpzoo.utils import quat as Q

FK_CHECK_TOL_M = 0.01  # a stored clip whose body positions FK cannot reproduce is for another model


@dataclass(frozen=True)
class RootTrajectory:
    """A clip before conversion: T frames at `fps`.

    root_pos: (T, 3) m, world frame. root_quat: (T, 4) w x y z, world frame.
    joint_pos: (T, 29) rad in g1.JOINT_NAMES order.
    """

    name: str
    fps: float
    root_pos: np.ndarray
    root_quat: np.ndarray
    joint_pos: np.ndarray

    def __post_init__(self) -> None:
        t = len(self.root_pos)
        if t < 2:
            raise MotionError(f"clip {self.name}: needs at least 2 frames, has {t}")
        for k, shape in (("root_pos", (t, 3)), ("root_quat", (t, 4)), ("joint_pos", (t, g1.NUM_JOINTS))):
            if getattr(self, k).shape != shape:
                raise MotionError(f"clip {self.name}: {k} has shape {getattr(self, k).shape}, expected {shape}")
        if not all(np.isfinite(getattr(self, k)).all() for k in ("root_pos", "root_quat", "joint_pos")):
            raise MotionError(f"clip {self.name}: has NaN or infinite values")
        norms = np.linalg.norm(self.root_quat, axis=-1)
        if np.abs(norms - 1.0).max() > 0.01:
            raise MotionError(
                f"clip {self.name}: root quaternions are not unit (|q| in [{norms.min():.3f}, {norms.max():.3f}]); "
                "is the column order right (LaFAN1 CSV: x y z w)?"
            )

    @property
    def duration_s(self) -> float:
        return (len(self.root_pos) - 1) / self.fps


def resample(traj: RootTrajectory, fps: float) -> RootTrajectory:
    """The trajectory at `fps`: frames at k / fps for k = 0 .. floor(duration * fps), lerp and slerp."""
    t_src = len(traj.root_pos)
    n = int(np.floor(traj.duration_s * fps + 1e-9)) + 1
    s = np.arange(n) * (traj.fps / fps)  # fractional source index of each target frame
    i0 = np.clip(np.floor(s).astype(np.int64), 0, t_src - 2)
    a = s - i0  # in [0, 1]
    lerp = lambda x: x[i0] + a[:, None] * (x[i0 + 1] - x[i0])  # noqa: E731
    q = torch.from_numpy(traj.root_quat.astype(np.float64))
    root_quat = Q.slerp(q[i0], q[i0 + 1], torch.from_numpy(a)).numpy()
    return RootTrajectory(
        traj.name, float(fps), lerp(traj.root_pos.astype(np.float64)), root_quat,
        lerp(traj.joint_pos.astype(np.float64)),
    )  # fmt: skip


def forward_kinematics(robot: Robot, root_pos: np.ndarray, root_quat: np.ndarray, joint_pos: np.ndarray):
    """MuJoCo kinematics of every frame: body_pos_w (T, 30, 3), body_quat_w (T, 30, 4) w x y z.

    root_pos (T, 3), root_quat (T, 4) w x y z, joint_pos (T, 29) in g1.JOINT_NAMES order.
    """
    model = robot.model
    data = mujoco.MjData(model)
    t = len(root_pos)
    qpos = np.tile(robot.nominal_qpos, (t, 1))
    qpos[:, 0:3], qpos[:, 3:7] = root_pos, root_quat
    qpos[:, robot.joint_qpos_adr] = joint_pos
    pos = np.empty((t, model.nbody - 1, 3))
    quat = np.empty((t, model.nbody - 1, 4))
    for k in range(t):
        data.qpos[:] = qpos[k]
        mujoco.mj_kinematics(model, data)
        pos[k], quat[k] = data.xpos[1:], data.xquat[1:]
    return pos, quat


def finite_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """d x / d t along axis 0: central differences inside, second-order one-sided at both ends."""
    return np.gradient(x, dt, axis=0, edge_order=2 if len(x) >= 3 else 1)


def angular_velocity(quat: np.ndarray, dt: float) -> np.ndarray:
    """World-frame angular velocity (T, ..., 3) rad/s of orientations quat (T, ..., 4) w x y z.

    Inside: rotvec(q[t+1] ⊗ q[t-1]^*) / (2 dt); ends: rotvec(q[1] ⊗ q[0]^*) / dt and its mirror.
    """
    q = torch.from_numpy(quat.astype(np.float64))
    w = torch.empty(q.shape[:-1] + (3,), dtype=q.dtype)
    w[1:-1] = Q.to_axis_angle(Q.multiply(q[2:], Q.conjugate(q[:-2]))) / (2.0 * dt)
    w[0] = Q.to_axis_angle(Q.multiply(q[1], Q.conjugate(q[0]))) / dt
    w[-1] = Q.to_axis_angle(Q.multiply(q[-1], Q.conjugate(q[-2]))) / dt
    return w.numpy()


def to_clip(
    traj: RootTrajectory,
    robot: Robot,
    *,
    fps: float = 50.0,
    source: str = "",
    license: str = "",
    synthetic: bool = False,
    meta: dict[str, str] | None = None,
) -> Clip:
    """Resample to `fps`, run forward kinematics for all bodies, take finite-difference velocities."""
    tr = resample(traj, fps) if abs(traj.fps - fps) > 1e-9 else traj
    root_quat = Q.standardize(Q.normalize(torch.from_numpy(tr.root_quat.astype(np.float64)))).numpy()
    body_pos, body_quat = forward_kinematics(robot, tr.root_pos, root_quat, tr.joint_pos)
    dt = 1.0 / fps
    return Clip(
        name=traj.name,
        fps=float(fps),
        joint_pos=tr.joint_pos,
        joint_vel=finite_difference(tr.joint_pos, dt),
        body_pos_w=body_pos,
        body_quat_w=body_quat,
        body_lin_vel_w=finite_difference(body_pos, dt),
        body_ang_vel_w=angular_velocity(body_quat, dt),
        body_names=robot.body_names,
        joint_names=g1.JOINT_NAMES,
        robot_hash=kinematics_hash(robot.model),
        source=source,
        license=license,
        synthetic=synthetic,
        meta={"processing": f"resampled {traj.fps:g}->{fps:g} Hz (lerp/slerp), MuJoCo FK, finite differences"}
        | (meta or {}),
    )


def fk_error_m(clip_arrays: dict[str, np.ndarray], robot: Robot, stride: int = 1) -> float:
    """Largest distance (m) between stored body positions and FK of the stored root and joints.

    clip_arrays: mjlab layout, body_pos_w (T, 30, 3), body_quat_w (T, 30, 4) w x y z, joint_pos (T, 29).
    """
    bp = clip_arrays["body_pos_w"][::stride].astype(np.float64)
    bq = clip_arrays["body_quat_w"][::stride, 0].astype(np.float64)
    pos, _ = forward_kinematics(robot, bp[:, 0], bq, clip_arrays["joint_pos"][::stride])
    return float(np.linalg.norm(pos - bp, axis=-1).max())


def from_mjlab_arrays(
    name: str,
    arrays: dict[str, np.ndarray],
    robot: Robot,
    *,
    fps: float = 50.0,
    source: str = "",
    license: str = "",
    body_names: tuple[str, ...] | None = None,
    joint_names: tuple[str, ...] | None = None,
) -> Clip:
    """A clip from mjlab's npz layout (arrays: fps, joint_pos, joint_vel, body_pos_w, body_quat_w,
    body_lin_vel_w, body_ang_vel_w; bodies (T, 30, ·) world frame, quaternions w x y z).

    Names stored in the file are checked against the robot; without them the body
    order is checked by forward kinematics (refused beyond 1 cm). At the target rate
    the stored arrays are kept; otherwise root and joints are resampled and the rest
    recomputed.
    """
    if joint_names is not None and tuple(joint_names) != g1.JOINT_NAMES:
        raise MotionError(f"clip {name}: its joint names/order differ from the robot's")
    if body_names is not None and tuple(body_names) != robot.body_names:
        raise MotionError(f"clip {name}: its body names/order differ from the robot's")
    nb = len(robot.body_names)
    t = len(arrays["joint_pos"])
    for k in ("body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w"):
        if arrays[k].shape[:2] != (t, nb):
            raise MotionError(
                f"clip {name}: {k} has shape {arrays[k].shape}, expected ({t}, {nb}, ·): bodies of another model?"
            )
    if arrays["joint_pos"].shape != (t, g1.NUM_JOINTS):
        raise MotionError(f"clip {name}: joint_pos has shape {arrays['joint_pos'].shape}, expected ({t}, 29)")
    err = fk_error_m(arrays, robot, stride=max(1, t // 50))
    if err > FK_CHECK_TOL_M:
        raise MotionError(
            f"clip {name}: forward kinematics misses its stored body positions by {err * 1000:.0f} mm: "
            "bodies or joints in another order, or another robot model"
        )
    src_fps = float(np.asarray(arrays["fps"]).reshape(-1)[0])
    if abs(src_fps - fps) > 1e-9:
        traj = RootTrajectory(
            name, src_fps, arrays["body_pos_w"][:, 0].astype(np.float64),
            arrays["body_quat_w"][:, 0].astype(np.float64), arrays["joint_pos"].astype(np.float64),
        )  # fmt: skip
        return to_clip(traj, robot, fps=fps, source=source, license=license)
    keys = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")
    return Clip(
        name=name,
        fps=fps,
        **{k: np.asarray(arrays[k], dtype=np.float32) for k in keys},
        body_names=robot.body_names,
        joint_names=g1.JOINT_NAMES,
        robot_hash=kinematics_hash(robot.model),
        source=source,
        license=license,
        meta={"processing": f"stored arrays kept (mjlab layout at {fps:g} Hz; FK check {err * 1000:.3f} mm)"},
    )
