"""Protocol specs (`kind: protocol`): what an evaluation runs and how each number is defined.

A protocol fixes the seed, the number of rollouts and their duration, the
task-specific settings (one typed section, named like the task), and for every
metric its definition, unit, direction and how it is aggregated from the
per-episode rows. Its identity is `content_hash()`: the sha256 of the canonical
JSON of the resolved spec (after `extends:` and overrides), recorded in every
result so that two numbers are only compared when they come from the same protocol.

The fall and upright definitions are not settings: they live once in
`hmpzoo.eval.metrics` (`is_fallen`, `is_upright`) and no protocol can change them.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path
from typing import Literal

from pydantic import Field, PositiveFloat, PositiveInt, model_validator

from hmpzoo.assets.g1 import TRACKED_BODIES
from hmpzoo.specs.base import Spec
from hmpzoo.specs.loader import SpecError, load_spec

TASKS = ("tracking_fidelity", "velocity_tracking", "speed_progression", "navigation", "recovery", "codebook")
Task = Literal["tracking_fidelity", "velocity_tracking", "speed_progression", "navigation", "recovery", "codebook"]
Scalar = float | int | bool | str


class MetricDef(Spec):
    """One reported number: its meaning, unit, direction, and how it follows from the rows.

    stat: `mean` of `column` over the rows of `table` (NaN/null rows dropped),
    with a bootstrap CI and the std over rows; `rate`: share of True in a bool
    column, in percent; `ratio`: sum(column) / sum(denominator), CI by resampling
    rows; `sum`: total, no CI. `where` keeps only rows whose columns equal the given values;
    `scale` multiplies mean, ratio and sum (e.g. 100 to report a ratio in %).
    """

    name: str = Field(..., pattern=r"^[A-Za-z0-9_.@\-]+$")
    definition: str = Field(..., min_length=1, description="what the number means, in words a reader can check")
    unit: str = Field(..., description="e.g. mm, rad, m/s, rad/s, %, s, 1")
    direction: Literal["lower", "higher", "none"] = Field(..., description="which way is better")
    stat: Literal["mean", "rate", "ratio", "sum"] = "mean"
    table: str = "episodes"
    column: str | None = Field(None, description="the row column aggregated (default: the metric name)")
    denominator: str | None = Field(None, description="ratio only: the column summed below the line")
    where: dict[str, Scalar] = Field(default_factory=dict)
    ci: bool = Field(True, description="compute a bootstrap 95% CI")
    scale: float = Field(1.0, description="mean/ratio/sum: multiply by this (100 for a share in %)")

    @model_validator(mode="after")
    def _check(self) -> MetricDef:
        if (self.stat == "ratio") != (self.denominator is not None):
            raise ValueError("denominator is required for stat 'ratio' and only allowed there")
        if self.stat == "rate" and (self.unit != "%" or self.scale != 1.0):
            raise ValueError("stat 'rate' is a percentage: unit must be '%' and scale 1")
        return self

    @property
    def source(self) -> str:
        return self.column or self.name


class BootstrapSpec(Spec):
    """How confidence intervals are drawn: percentile bootstrap with a fixed seed (deterministic)."""

    n_resamples: PositiveInt = 10_000
    level: float = Field(0.95, gt=0, lt=1)
    seed: int = 0


class Range(Spec):
    """A closed interval [low, high]."""

    low: float
    high: float

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.low > self.high:
            raise ValueError(f"low {self.low} > high {self.high}")
        return self


class CommandRanges(Spec):
    """Velocity commands drawn uniformly per axis, base frame."""

    vx_mps: Range = Range(low=-1.0, high=3.0)
    vy_mps: Range = Range(low=-1.0, high=1.0)
    wz_radps: Range = Range(low=-3.0, high=3.0)
    resample_s: PositiveFloat = Field(5.0, description="a new command every this many seconds")
    standing_share: float = Field(0.0, ge=0, le=1, description="share of commands that are exactly zero")


class TrackingFidelitySpec(Spec):
    """Tracking a motion set: body/joint errors against the reference, action statistics."""

    motion_set: str = Field(..., description="motion-set spec (path relative to specs/ or a motion id)")
    tracked_bodies: list[str] = Field(default_factory=lambda: list(TRACKED_BODIES))
    reference_frame: Literal["anchor_relative", "world"] = Field(
        "anchor_relative", description="score against the reference re-anchored on the robot's torso"
    )
    start: Literal["sampled", "clip_start"] = Field("sampled", description="reference state init time in clip")
    stop_on_termination: bool = Field(
        True, description="a rollout's steps after its first tracking termination do not count"
    )


class VelocityTrackingSpec(Spec):
    """Following random velocity commands in the final command range."""

    commands: CommandRanges = CommandRanges()
    active_depth: int = Field(8, ge=1, description="RVQ stages the task policy may use (M_act)")


class SpeedProgressionSpec(Spec):
    """Forward speeds held in turn along a fixed heading, yaw rate from a P heading controller."""

    speeds_mps: list[float] = Field(default_factory=lambda: [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0])
    hold_s: PositiveFloat = 5.0
    settle_s: float = Field(
        1.0, ge=0, description="seconds at the start of each hold left out of its statistics (transient)"
    )
    heading_rad: float = 0.0
    heading_gain: PositiveFloat = Field(1.0, description="yaw-rate command = gain * heading error, 1/s")
    max_yaw_rate_radps: PositiveFloat = 1.0
    active_depth: int | None = Field(None, ge=1, description="M_act; None: the policy's own depth")

    @model_validator(mode="after")
    def _check(self) -> SpeedProgressionSpec:
        if self.settle_s >= self.hold_s:
            raise ValueError("settle_s must be shorter than hold_s")
        return self

    @property
    def duration_s(self) -> float:
        return self.hold_s * len(self.speeds_mps)


class GoalSequence(Spec):
    """A scripted goal sequence in the frame of the robot's start pose (x forward, y left), m.

    kind `points`: the listed points. `slalom`: gates `spacing_m` apart along x,
    alternating +/- `amplitude_m` in y. `circle`: `count` points on a circle of
    `radius_m` centred at (0, radius) (a left turn from the start). `zigzag`
    (high curvature): legs of `spacing_m` that turn by `turn_deg` alternately left and right.
    """

    name: str
    kind: Literal["points", "slalom", "circle", "zigzag"]
    points: list[tuple[float, float]] | None = None
    count: PositiveInt = 8
    spacing_m: PositiveFloat = 2.0
    amplitude_m: PositiveFloat = 1.0
    radius_m: PositiveFloat = 2.0
    turn_deg: float = Field(120.0, gt=0, lt=180)

    @model_validator(mode="after")
    def _check(self) -> GoalSequence:
        if (self.kind == "points") != (self.points is not None):
            raise ValueError("points are required for kind 'points' and only allowed there")
        if self.points is not None and not self.points:
            raise ValueError("points must not be empty")
        return self

    def goals(self) -> list[tuple[float, float]]:
        """The goal points, in order, start frame, m."""
        if self.kind == "points":
            return [tuple(p) for p in self.points or []]
        if self.kind == "slalom":
            return [((i + 1) * self.spacing_m, self.amplitude_m * (1 if i % 2 == 0 else -1)) for i in range(self.count)]
        if self.kind == "circle":
            r = self.radius_m
            out = []
            for i in range(1, self.count + 1):
                a = 2.0 * math.pi * i / self.count
                out.append((r * math.sin(a), r - r * math.cos(a)))
            return out
        # zigzag: heading changes by +/- (180 - inner) each leg
        x = y = heading = 0.0
        out = []
        for i in range(self.count):
            x += self.spacing_m * math.cos(heading)
            y += self.spacing_m * math.sin(heading)
            out.append((x, y))
            heading += math.radians(self.turn_deg) * (1 if i % 2 == 0 else -1)
        return out


class NavigationSpec(Spec):
    """Point goals given one at a time; the next appears when the current one is reached."""

    sequences: list[GoalSequence] = Field(..., min_length=1)
    assignment: Literal["round_robin"] = Field("round_robin", description="rollout i runs sequence i mod count")
    reach_radius_m: PositiveFloat = 0.5
    repeat: bool = Field(True, description="start the sequence again (from the current pose) when done")


class Kick(Spec):
    """An instantaneous change of the base linear velocity, base frame (sign drawn at random)."""

    axis: Literal["sagittal", "lateral"]
    speed_mps: PositiveFloat


class RecoverySpec(Spec):
    """Velocity tracking under repeated strong kicks; falling is not terminal."""

    commands: CommandRanges = CommandRanges()
    kicks: list[Kick] = Field(
        default_factory=lambda: [Kick(axis="sagittal", speed_mps=5.0), Kick(axis="lateral", speed_mps=3.0)]
    )
    kick_choice: Literal["random", "alternate"] = "random"
    kick_interval_s: PositiveFloat = 5.0
    first_kick_s: PositiveFloat = 5.0
    recovery_window_s: PositiveFloat = Field(5.0, description="a fall counts as recovered if upright within this")
    active_depth: int = Field(8, ge=1)


class CodebookSpec(Spec):
    """Latent-space statistics of an HMP on expert rollouts (RT vs STE analysis)."""

    motion_set: str
    num_stages: PositiveInt = 8
    num_codes: PositiveInt = 1024
    coarse_stages: PositiveInt = Field(3, description="stages 1..coarse are 'coarse', the rest 'fine'")

    @model_validator(mode="after")
    def _check(self) -> CodebookSpec:
        if self.coarse_stages >= self.num_stages:
            raise ValueError("coarse_stages must be fewer than num_stages")
        return self


class ProtocolSpec(Spec):
    """An evaluation protocol: rollouts, seed, task settings and metric definitions."""

    kind: Literal["protocol"] = "protocol"
    name: str = Field(..., pattern=r"^[a-z0-9_]+$")
    version: str = Field(..., description="bumped whenever a change would alter its numbers")
    description: str = ""
    task: Task
    seed: int = 1
    num_envs: PositiveInt = 1024
    duration_s: PositiveFloat = 30.0
    key_columns: list[str] = Field(
        default_factory=lambda: ["env"], description="row columns that identify an episode (for paired tests)"
    )
    bootstrap: BootstrapSpec = BootstrapSpec()
    metrics: list[MetricDef] = Field(..., min_length=1)
    tracking_fidelity: TrackingFidelitySpec | None = None
    velocity_tracking: VelocityTrackingSpec | None = None
    speed_progression: SpeedProgressionSpec | None = None
    navigation: NavigationSpec | None = None
    recovery: RecoverySpec | None = None
    codebook: CodebookSpec | None = None

    @model_validator(mode="after")
    def _one_section(self) -> ProtocolSpec:
        if getattr(self, self.task) is None:
            raise ValueError(f"task {self.task!r} needs its `{self.task}:` section")
        others = [t for t in TASKS if t != self.task and getattr(self, t) is not None]
        if others:
            raise ValueError(f"section(s) {', '.join(others)} do not belong to task {self.task!r}")
        names = [m.name for m in self.metrics]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"metric names repeat: {', '.join(dup)}")
        if self.task == "speed_progression" and self.speed_progression is not None:
            need = self.speed_progression.duration_s
            if self.duration_s + 1e-9 < need:
                raise ValueError(f"duration_s {self.duration_s} is shorter than the progression ({need} s)")
        return self

    @property
    def settings(self) -> Spec:
        """The task-specific section."""
        return getattr(self, self.task)

    def canonical_json(self) -> str:
        """The resolved spec as canonical JSON: sorted keys, no whitespace, UTF-8."""
        return json.dumps(
            self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"), ensure_ascii=False, allow_nan=False
        )

    def content_hash(self) -> str:
        """sha256 (hex) of `canonical_json()`: the protocol's identity in results."""
        return hashlib.sha256(self.canonical_json().encode()).hexdigest()

    def metric(self, name: str) -> MetricDef:
        for m in self.metrics:
            if m.name == name:
                return m
        raise KeyError(f"protocol {self.name} has no metric {name!r}")


def protocols_dir() -> Path:
    """The shipped protocol specs: `specs/protocols/` of the hmpzoo checkout."""
    return Path(__file__).resolve().parents[2] / "specs" / "protocols"


def load_protocol(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> ProtocolSpec:
    """Load a protocol by file path or by name (`velocity_tracking` -> specs/protocols/velocity_tracking.yaml).

    Raises SpecError (one line) for an unknown name or an invalid spec.
    """
    p = Path(name_or_path)
    if not p.suffix and not p.exists():
        p = protocols_dir() / f"{name_or_path}.yaml"
        if not p.is_file():
            known = sorted(f.stem for f in protocols_dir().glob("*.yaml"))
            raise SpecError(f"unknown protocol {str(name_or_path)!r} (known: {', '.join(known)})")
    return load_spec(ProtocolSpec, p, overrides)
