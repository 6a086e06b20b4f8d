"""Unitree G1 (29 DoF) constants: the one place for the robot's numbers.

Joint order is the LaFAN1 CSV column order and the order of every action and
joint-space tensor in hmpzoo. Bodies are always looked up by name in the
compiled model; the names here only say which bodies a term uses.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

_LEG = ("hip_pitch", "hip_roll", "hip_yaw", "knee", "ankle_pitch", "ankle_roll")
_ARM = ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll", "wrist_pitch", "wrist_yaw")

JOINT_NAMES: tuple[str, ...] = (
    *(f"left_{j}_joint" for j in _LEG),
    *(f"right_{j}_joint" for j in _LEG),
    "waist_yaw_joint",
    "waist_roll_joint",
    "waist_pitch_joint",
    *(f"left_{j}_joint" for j in _ARM),
    *(f"right_{j}_joint" for j in _ARM),
)
NUM_JOINTS = len(JOINT_NAMES)  # 29

ROOT_BODY = "pelvis"
ANCHOR_BODY = "torso_link"
TRACKED_BODIES: tuple[str, ...] = (
    "pelvis",
    "left_hip_roll_link",
    "left_knee_link",
    "left_ankle_roll_link",
    "right_hip_roll_link",
    "right_knee_link",
    "right_ankle_roll_link",
    "torso_link",
    "left_shoulder_roll_link",
    "left_elbow_link",
    "left_wrist_yaw_link",
    "right_shoulder_roll_link",
    "right_elbow_link",
    "right_wrist_yaw_link",
)
END_EFFECTOR_BODIES: tuple[str, ...] = (
    "left_ankle_roll_link",
    "right_ankle_roll_link",
    "left_wrist_yaw_link",
    "right_wrist_yaw_link",
)
FOOT_BODIES: tuple[str, ...] = ("left_ankle_roll_link", "right_ankle_roll_link")
FOOT_GEOM_PATTERN = r"^(left|right)_foot[1-7]_collision$"
COLLISION_GEOM_PATTERN = r".*_collision$"
# Pairs of bodies whose collision geoms never collide with each other.
EXCLUDED_BODY_PAIRS: tuple[tuple[str, str], ...] = (
    ("left_elbow_link", "left_wrist_pitch_link"),
    ("right_elbow_link", "right_wrist_pitch_link"),
    ("pelvis", "left_hip_roll_link"),
    ("pelvis", "right_hip_roll_link"),
)
FOOT_FRICTION = 0.6
SELF_CONTACT_FORCE_N = 10.0  # a self contact counts (penalty, flags) above this normal force (mjlab)

NATURAL_FREQ = 2.0 * math.pi * 10.0  # rad/s
DAMPING_RATIO = 2.0


@dataclass(frozen=True)
class Motor:
    """A G1 motor class: reflected inertia (armature) and effort limit."""

    name: str
    armature: float  # kg m^2
    effort_limit: float  # N m

    @property
    def kp(self) -> float:
        return self.armature * NATURAL_FREQ**2

    @property
    def kd(self) -> float:
        return 2.0 * DAMPING_RATIO * self.armature * NATURAL_FREQ

    @property
    def action_scale(self) -> float:
        """rad of joint target per unit of action: 0.25 * effort / kp."""
        return 0.25 * self.effort_limit / self.kp


def _reflected_inertia(rotor: tuple[float, float, float], gears: tuple[float, float, float]) -> float:
    """Rotor inertias of a two-stage planetary gearbox reflected to the joint: kg m^2."""
    (i0, i1, i2), (g0, g1, g2) = rotor, gears
    return i0 * (g0 * g1 * g2) ** 2 + i1 * g2**2 + i2


_A5020 = _reflected_inertia((0.139e-4, 0.017e-4, 0.169e-4), (1.0, 1 + 46 / 18, 1 + 56 / 16))
_A7520_14 = _reflected_inertia((0.489e-4, 0.098e-4, 0.533e-4), (1.0, 4.5, 1 + 48 / 22))
_A7520_22 = _reflected_inertia((0.489e-4, 0.109e-4, 0.738e-4), (1.0, 4.5, 5.0))
_A4010 = _reflected_inertia((0.068e-4, 0.0, 0.0), (1.0, 5.0, 5.0))

MOTOR_5020 = Motor("5020", _A5020, 25.0)
MOTOR_7520_14 = Motor("7520-14", _A7520_14, 88.0)
MOTOR_7520_22 = Motor("7520-22", _A7520_22, 139.0)
MOTOR_4010 = Motor("4010", _A4010, 5.0)
MOTOR_DUAL_5020 = Motor("2x5020", 2 * _A5020, 50.0)  # waist roll/pitch and ankles: 4-bar linkages


def motor_of(joint: str) -> Motor:
    """The motor class driving a joint (by name)."""
    j = joint.removeprefix("left_").removeprefix("right_").removesuffix("_joint")
    if j in ("shoulder_pitch", "shoulder_roll", "shoulder_yaw", "elbow", "wrist_roll"):
        return MOTOR_5020
    if j in ("hip_pitch", "hip_yaw", "waist_yaw"):
        return MOTOR_7520_14
    if j in ("hip_roll", "knee"):
        return MOTOR_7520_22
    if j in ("wrist_pitch", "wrist_yaw"):
        return MOTOR_4010
    if j in ("waist_roll", "waist_pitch", "ankle_pitch", "ankle_roll"):
        return MOTOR_DUAL_5020
    raise KeyError(f"no G1 motor drives joint {joint!r}")


MOTORS: tuple[Motor, ...] = tuple(motor_of(j) for j in JOINT_NAMES)
KP: tuple[float, ...] = tuple(m.kp for m in MOTORS)
KD: tuple[float, ...] = tuple(m.kd for m in MOTORS)
EFFORT_LIMIT: tuple[float, ...] = tuple(m.effort_limit for m in MOTORS)
ACTION_SCALE: tuple[float, ...] = tuple(m.action_scale for m in MOTORS)

NOMINAL_BASE_HEIGHT = 0.76
_NOMINAL = {
    "hip_pitch": -0.312,
    "knee": 0.669,
    "ankle_pitch": -0.363,
    "elbow": 0.6,
    "shoulder_pitch": 0.2,
}


def _nominal(joint: str) -> float:
    if joint == "left_shoulder_roll_joint":
        return 0.2
    if joint == "right_shoulder_roll_joint":
        return -0.2
    return _NOMINAL.get(joint.removeprefix("left_").removeprefix("right_").removesuffix("_joint"), 0.0)


NOMINAL_JOINT_POS: tuple[float, ...] = tuple(_nominal(j) for j in JOINT_NAMES)
FALL_TILT_RAD = math.radians(70.0)  # torso tilt beyond which the robot has fallen
