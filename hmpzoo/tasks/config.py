"""Task sections of a spec: the tracking, velocity, navigation and recovery task specs (`kind: task`)."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, PositiveFloat, model_validator

from hmpzoo.motion.config import MotionSamplingSpec
from hmpzoo.specs.base import Spec

Range = tuple[float, float]


class CommandRange(Spec):
    vx: Range = (-1.0, 3.0)
    vy: Range = (-1.0, 1.0)
    wz: Range = (-3.0, 3.0)


class VelocityRewardSpec(Spec):
    track_lin_vel: float = 1.0
    track_ang_vel: float = 0.5
    lin_vel_std: float = 0.5
    ang_vel_std: float = 0.5
    flat_orientation: float = -1.0
    action_rate: float = -0.01
    fall: float = -10.0


class VelocityTaskSpec(Spec):
    """Velocity commands, their curriculum, rewards and the episode length."""

    kind: Literal["task"] = "task"
    name: Literal["velocity"] = "velocity"
    episode_length_s: float = Field(20.0, gt=0)
    resample_s: float = Field(10.0, gt=0, description="seconds between command resamples")
    initial: CommandRange = CommandRange(vx=(0.0, 1.0), vy=(0.0, 0.0), wz=(0.0, 0.0))
    final: CommandRange = CommandRange()
    curriculum_iterations: int = Field(1500, ge=0, description="PPO iterations to widen initial -> final")
    standing_share: float = Field(0.0, ge=0, le=1, description="share of commands that are exactly zero")
    rewards: VelocityRewardSpec = VelocityRewardSpec()


class KickSpec(Spec):
    """A change of the base linear velocity, horizontal, in the heading frame; sign at random."""

    axis: Literal["sagittal", "lateral"]
    speed_mps: PositiveFloat


class RecoveryRewardSpec(Spec):
    track_lin_vel: float = 1.0
    track_ang_vel: float = 0.5
    lin_vel_std: float = 0.5
    ang_vel_std: float = 0.5
    upright: float = 1.0
    standing: float = 0.5
    action_rate: float = -0.01


def _default_kicks() -> list[KickSpec]:
    return [KickSpec(axis="sagittal", speed_mps=5.0), KickSpec(axis="lateral", speed_mps=3.0)]


class RecoveryTaskSpec(Spec):
    """Velocity commands, fallen starts, kicks and rewards of fall-recovery velocity tracking."""

    kind: Literal["task"] = "task"
    name: Literal["recovery"] = "recovery"
    episode_length_s: float = Field(20.0, gt=0)
    commands: CommandRange = CommandRange()
    resample_s: PositiveFloat = Field(10.0, description="seconds between command resamples")
    standing_share: float = Field(0.1, ge=0, le=1, description="share of commands that are exactly zero")
    motions: Path | None = Field(None, description="motion-set spec (YAML) holding the fall-and-get-up clips")
    fall_clips: str = Field("*fallAndGetUp*", description="glob over clip names: the clips fallen poses come from")
    fallen_start_share: float = Field(0.3, ge=0, le=1, description="share of episodes that start fallen")
    fallen_tilt_deg: float = Field(70.0, gt=0, lt=180, description="a reference frame is fallen beyond this tilt")
    fallen_max_height_m: float = Field(0.35, gt=0, description="... or with the pelvis below this height")
    lying_fallback: bool = Field(True, description="lie the nominal pose on its front/back when no fall clip exists")
    lying_clearance_m: float = Field(0.02, ge=0, description="gap between the floor and the lying pose at start")
    kicks: list[KickSpec] = Field(default_factory=_default_kicks)
    kick_choice: Literal["random", "alternate"] = "random"
    first_kick_s: Range = Field((2.0, 5.0), description="time of an episode's first kick, uniform, s")
    kick_interval_s: Range = Field((3.0, 6.0), description="time between kicks, uniform, s")
    curriculum_iterations: int = Field(3000, ge=0, description="PPO iterations from the initial to the full task")
    initial_commands: CommandRange = Field(CommandRange(vx=(0.0, 1.0), vy=(0.0, 0.0), wz=(0.0, 0.0)),
                                           description="command range at curriculum level 0 (-> commands)")  # fmt: skip
    initial_kick_scale: float = Field(0.2, ge=0, le=1, description="kick speeds x this at level 0 (-> x 1)")
    rewards: RecoveryRewardSpec = RecoveryRewardSpec()

    @model_validator(mode="after")
    def _check(self) -> RecoveryTaskSpec:
        for name in ("first_kick_s", "kick_interval_s"):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name}: need 0 < low <= high, got ({lo}, {hi})")
        return self


class GoalRingSpec(Spec):
    """Training goals: uniform over the area of a ring around the base, any direction. A curriculum grows the
    outer radius from `initial_max_radius_m` to `max_radius_m`."""

    min_radius_m: PositiveFloat = 1.0
    max_radius_m: PositiveFloat = 5.0
    initial_max_radius_m: PositiveFloat = Field(2.0, description="outer radius at curriculum level 0")

    @model_validator(mode="after")
    def _ordered(self) -> GoalRingSpec:
        if not self.min_radius_m <= self.initial_max_radius_m <= self.max_radius_m:
            raise ValueError(f"need min_radius_m <= initial_max_radius_m <= max_radius_m, got {self.min_radius_m}, "
                             f"{self.initial_max_radius_m}, {self.max_radius_m}")  # fmt: skip
        return self


class NavigationRewardSpec(Spec):
    progress: float = Field(1.0, description="per m of distance decrease (weight x approach speed x dt)")
    progress_clip_mps: PositiveFloat = Field(4.0, description="approach speed clipped to +/- this, m/s")
    reach: float = Field(1.0, description="bonus per goal reached (not scaled by dt)")
    flat_orientation: float = -1.0
    action_rate: float = -0.01
    fall: float = -10.0


class NavigationTaskSpec(Spec):
    """Point goals around the robot, rewards and the episode length."""

    kind: Literal["task"] = "task"
    name: Literal["navigation"] = "navigation"
    episode_length_s: float = Field(20.0, gt=0)
    reach_radius_m: PositiveFloat = 0.5
    goals: GoalRingSpec = GoalRingSpec()
    goal_timeout_s: PositiveFloat | None = Field(
        10.0, description="a goal not reached within this many seconds is replaced (null: never)"
    )
    curriculum_iterations: int = Field(1000, ge=0, description="PPO iterations to grow the goal ring to full size")
    rewards: NavigationRewardSpec = NavigationRewardSpec()


class Term(Spec):
    weight: float
    std: float | None = None


def _default_rewards() -> dict[str, Term]:
    return {
        "anchor_pos": Term(weight=0.5, std=0.3),
        "anchor_ori": Term(weight=0.5, std=0.4),
        "body_pos": Term(weight=1.0, std=0.3),
        "body_ori": Term(weight=1.0, std=0.4),
        "body_lin_vel": Term(weight=1.0, std=1.0),
        "body_ang_vel": Term(weight=1.0, std=3.14),
        "action_rate": Term(weight=-0.1),
        "joint_limits": Term(weight=-10.0),
        "self_collision": Term(weight=-10.0),
    }


class TrackingTaskSpec(Spec):
    """The tracking task of phase 1 (mjlab's G1 tracking settings by default)."""

    name: Literal["tracking"] = "tracking"
    motions: Path = Field(description="motion-set spec (YAML), relative to the working directory")
    sampling: MotionSamplingSpec = Field(default_factory=MotionSamplingSpec, description="start states and RSI noise")
    episode_length_s: float = Field(10.0, gt=0)
    rewards: dict[str, Term] = Field(default_factory=_default_rewards)
    anchor_height_limit: float = Field(0.25, description="m, terminate beyond this anchor height error")
    gravity_z_limit: float = Field(0.8, description="terminate beyond this anchor projected-gravity z difference")
    end_effector_height_limit: float = Field(0.25, description="m, ankles and wrists")
