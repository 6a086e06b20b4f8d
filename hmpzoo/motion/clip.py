"""A converted reference clip: the robot's full kinematic state at a fixed rate, and its npz file.

The npz holds mjlab's keys (`fps`, `joint_pos`, `joint_vel`, `body_pos_w`,
`body_quat_w`, `body_lin_vel_w`, `body_ang_vel_w`) plus what hmpzoo needs to
refuse a clip made for another model: body and joint names, the robot hash,
the source, the license and whether the clip is synthetic.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import mujoco
import numpy as np

from hmpzoo.assets import g1
from hmpzoo.assets.robot import Robot

FORMAT_VERSION = 1
_ARRAYS = ("joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")


class MotionError(RuntimeError):
    """A clip or motion set cannot be read, fetched, converted or used; str() is one line."""


def kinematics_hash(model: mujoco.MjModel) -> str:
    """sha256 (16 hex) of a model's kinematic tree: body and joint names, parents, offsets, axes.

    Clips depend on nothing else, so a clip stays valid when actuators, contacts,
    solver options or meshes change, and is refused when the kinematics do.
    """
    h = hashlib.sha256()
    names = [model.body(i).name for i in range(model.nbody)] + [model.joint(i).name for i in range(model.njnt)]
    h.update("\0".join(names).encode())
    for arr in (model.body_parentid, model.jnt_type, model.jnt_bodyid, model.jnt_qposadr, model.jnt_dofadr):
        h.update(np.ascontiguousarray(arr, dtype=np.int64).tobytes())
    for arr in (model.body_pos, model.body_quat, model.jnt_pos, model.jnt_axis):
        h.update(np.round(np.asarray(arr, dtype=np.float64), 9).tobytes())
    return h.hexdigest()[:16]


@dataclass(frozen=True)
class Clip:
    """One reference motion at `fps` frames per second (T frames); arrays are float32.

    joint_pos, joint_vel: (T, 29) rad, rad/s, in `joint_names` order.
    body_pos_w: (T, B, 3) m, world frame; body_quat_w: (T, B, 4) w x y z, world frame.
    body_lin_vel_w: (T, B, 3) m/s of each body origin, world frame.
    body_ang_vel_w: (T, B, 3) rad/s, world frame. B = 30 bodies in `body_names` (MuJoCo) order.
    robot_hash: `kinematics_hash` of the model the clip was converted for.
    """

    name: str
    fps: float
    joint_pos: np.ndarray
    joint_vel: np.ndarray
    body_pos_w: np.ndarray
    body_quat_w: np.ndarray
    body_lin_vel_w: np.ndarray
    body_ang_vel_w: np.ndarray
    body_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    robot_hash: str
    source: str = ""
    license: str = ""
    synthetic: bool = False
    meta: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for k in _ARRAYS:  # float32 always: a fresh conversion equals its cached copy bit for bit
            object.__setattr__(self, k, np.asarray(getattr(self, k), dtype=np.float32))
        t, b = len(self.joint_pos), len(self.body_names)
        want = {
            "joint_pos": (t, len(self.joint_names)),
            "joint_vel": (t, len(self.joint_names)),
            "body_pos_w": (t, b, 3),
            "body_quat_w": (t, b, 4),
            "body_lin_vel_w": (t, b, 3),
            "body_ang_vel_w": (t, b, 3),
        }
        for k, shape in want.items():
            if getattr(self, k).shape != shape:
                raise MotionError(f"clip {self.name}: {k} has shape {getattr(self, k).shape}, expected {shape}")
        if t < 2:
            raise MotionError(f"clip {self.name}: needs at least 2 frames, has {t}")

    @property
    def num_frames(self) -> int:
        return len(self.joint_pos)

    @property
    def duration_s(self) -> float:
        """(T - 1) / fps: time from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    @property
    def root_pos_w(self) -> np.ndarray:
        """(T, 3) position of the root body (pelvis, the first body), world frame."""
        return self.body_pos_w[:, 0]

    @property
    def base_speed(self) -> np.ndarray:
        """(T,) planar speed of the root body, m/s."""
        return np.linalg.norm(self.body_lin_vel_w[:, 0, :2], axis=-1)

    def check_robot(self, robot: Robot) -> None:
        """Raise MotionError unless the clip was made for this robot's kinematics (names, then hash)."""
        robot_hash, body_names, joint_names = kinematics_hash(robot.model), robot.body_names, g1.JOINT_NAMES
        if tuple(self.joint_names) != tuple(joint_names):
            raise MotionError(f"clip {self.name}: its joint names/order differ from the robot's")
        if tuple(self.body_names) != tuple(body_names):
            diff = next(
                (i for i, (a, b) in enumerate(zip(self.body_names, body_names, strict=False)) if a != b),
                min(len(self.body_names), len(body_names)),
            )
            raise MotionError(
                f"clip {self.name}: its body names/order differ from the robot's (first at index {diff}; "
                f"{len(self.body_names)} vs {len(body_names)} bodies)"
            )
        if self.robot_hash != robot_hash:
            raise MotionError(
                f"clip {self.name}: converted for robot model {self.robot_hash}, not {robot_hash}; convert it again"
            )

    def with_name(self, name: str) -> Clip:
        return replace(self, name=name)

    def save(self, path: Path) -> Path:
        """Write the clip as an npz (float32 arrays, names as unicode arrays), atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(
            tmp,
            fps=np.array([self.fps]),
            **{k: getattr(self, k) for k in _ARRAYS},
            body_names=np.array(self.body_names),
            joint_names=np.array(self.joint_names),
            robot_hash=np.array(self.robot_hash),
            name=np.array(self.name),
            source=np.array(self.source),
            license=np.array(self.license),
            synthetic=np.array(self.synthetic),
            format_version=np.array(FORMAT_VERSION),
            meta_keys=np.array(list(self.meta), dtype=str),
            meta_values=np.array(list(self.meta.values()), dtype=str),
        )
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: Path) -> Clip:
        """Read a clip written by `save` (an hmpzoo npz); other npz layouts go through `convert`."""
        try:
            with np.load(path, allow_pickle=False) as z:
                if "robot_hash" not in z.files:
                    raise MotionError(f"{path}: not an hmpzoo clip (no robot_hash); convert it first")
                if int(z["format_version"]) != FORMAT_VERSION:
                    raise MotionError(f"{path}: clip format {int(z['format_version'])}, expected {FORMAT_VERSION}")
                return cls(
                    name=str(z["name"]),
                    fps=float(z["fps"].reshape(-1)[0]),
                    **{k: z[k] for k in _ARRAYS},
                    body_names=tuple(str(s) for s in z["body_names"]),
                    joint_names=tuple(str(s) for s in z["joint_names"]),
                    robot_hash=str(z["robot_hash"]),
                    source=str(z["source"]),
                    license=str(z["license"]),
                    synthetic=bool(z["synthetic"]),
                    meta=dict(zip(map(str, z["meta_keys"]), map(str, z["meta_values"]), strict=True)),
                )
        except (OSError, ValueError, KeyError) as e:
            raise MotionError(f"{path}: cannot read clip: {e}") from None
