"""Clip file formats read and written by hmpzoo (before conversion).

- LaFAN1 retargeted to G1: CSV, no header, one frame a row, 36 columns: root
  position x y z (m), root quaternion **x y z w**, then the 29 joint angles (rad)
  in g1.JOINT_NAMES order. Read into w x y z.
- npz, mjlab layout: fps, joint_pos (T, 29), joint_vel, body_pos_w, body_quat_w
  (w x y z), body_lin_vel_w, body_ang_vel_w (T, 30, ·); optional body_names,
  joint_names (checked against the robot).
- npz, minimal layout: fps, root_pos (T, 3), root_quat (T, 4) w x y z,
  joint_pos (T, 29); optional joint_names. Completed by forward kinematics.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

import numpy as np

from hmpzoo.assets import g1
from hmpzoo.motion.clip import MotionError
from hmpzoo.motion.convert import RootTrajectory

CSV_COLUMNS = 7 + g1.NUM_JOINTS  # 36
MJLAB_KEYS = ("fps", "joint_pos", "joint_vel", "body_pos_w", "body_quat_w", "body_lin_vel_w", "body_ang_vel_w")
MINIMAL_KEYS = ("fps", "root_pos", "root_quat", "joint_pos")


def read_lafan1_csv(path: Path, fps: float = 30.0, name: str | None = None) -> RootTrajectory:
    """A LaFAN1-G1 CSV as a trajectory (root quaternion reordered x y z w -> w x y z)."""
    path = Path(path)
    try:
        data = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as e:
        raise MotionError(f"{path}: not a LaFAN1 CSV: {e}") from None
    if data.shape[1] != CSV_COLUMNS:
        raise MotionError(
            f"{path}: {data.shape[1]} columns, expected {CSV_COLUMNS} (root xyz, root quat xyzw, 29 joints)"
        )
    xyzw = data[:, 3:7]
    return RootTrajectory(name or path.stem, float(fps), data[:, 0:3], xyzw[:, [3, 0, 1, 2]], data[:, 7:])


def write_lafan1_csv(traj: RootTrajectory, path: Path) -> Path:
    """Write a trajectory as a LaFAN1-G1 CSV (root quaternion as x y z w; full float precision)."""
    wxyz = traj.root_quat
    rows = np.concatenate([traj.root_pos, wxyz[:, [1, 2, 3, 0]], traj.joint_pos], axis=1)
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, rows, delimiter=",", fmt="%.17g")
    return Path(path)


def npz_layout(files: list[str]) -> Literal["mjlab", "minimal"] | None:
    if all(k in files for k in MJLAB_KEYS):
        return "mjlab"
    if all(k in files for k in MINIMAL_KEYS):
        return "minimal"
    return None


def read_npz(
    path: Path, layout: Literal["auto", "mjlab", "minimal"] = "auto"
) -> tuple[Literal["mjlab", "minimal"], dict[str, np.ndarray]]:
    """The arrays of an npz clip and its layout; names (if stored) as tuples under the same keys."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            files = list(z.files)
            found = npz_layout(files)
            if layout == "auto":
                if found is None:
                    raise MotionError(
                        f"{path}: neither mjlab's layout ({', '.join(MJLAB_KEYS)}) nor the minimal one "
                        f"({', '.join(MINIMAL_KEYS)}); has {', '.join(files)}"
                    )
                layout = found
            need = MJLAB_KEYS if layout == "mjlab" else MINIMAL_KEYS
            missing = [k for k in need if k not in files]
            if missing:
                raise MotionError(f"{path}: layout {layout} needs {', '.join(missing)}")
            out = {k: z[k] for k in need}
            for k in ("body_names", "joint_names"):
                if k in files:
                    out[k] = tuple(str(s) for s in z[k])
    except (OSError, ValueError) as e:
        raise MotionError(f"{path}: cannot read npz: {e}") from None
    return layout, out


def minimal_to_trajectory(name: str, arrays: dict[str, np.ndarray]) -> RootTrajectory:
    """A minimal-layout npz (fps, root_pos, root_quat w x y z, joint_pos) as a trajectory."""
    if "joint_names" in arrays and tuple(arrays["joint_names"]) != g1.JOINT_NAMES:
        raise MotionError(f"clip {name}: its joint names/order differ from the robot's")
    fps = float(np.asarray(arrays["fps"]).reshape(-1)[0])
    return RootTrajectory(
        name, fps, np.asarray(arrays["root_pos"], np.float64), np.asarray(arrays["root_quat"], np.float64),
        np.asarray(arrays["joint_pos"], np.float64),
    )  # fmt: skip
