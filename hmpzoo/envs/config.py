"""Domain randomization and observation noise: the env-level sections of a spec."""

from __future__ import annotations

from pydantic import Field, model_validator

from hmpzoo.specs.base import Spec

Range = tuple[float, float]


def _ordered(r: Range, name: str) -> None:
    if r[0] > r[1]:
        raise ValueError(f"{name}: low {r[0]} is above high {r[1]}")


class PushSpec(Spec):
    """Base-velocity pushes at random intervals."""

    enabled: bool = True
    interval_s: Range = (1.0, 3.0)
    lin_vel_xy: float = Field(0.5, ge=0, description="m/s, uniform in [-v, v] per axis")
    lin_vel_z: float = Field(0.2, ge=0)
    ang_vel: float = Field(0.52, ge=0, description="rad/s, uniform in [-w, w] per axis")


class RandomizationSpec(Spec):
    """Per-env physical parameters, drawn at every reset of that env."""

    enabled: bool = True
    foot_friction: Range = (0.3, 1.2)
    torso_com_offset: tuple[Range, Range, Range] = ((-0.025, 0.025), (-0.05, 0.05), (-0.05, 0.05))
    encoder_bias: float = Field(0.01, ge=0, description="rad, uniform in [-b, b] per joint, fixed per episode")
    push: PushSpec = PushSpec()

    @model_validator(mode="after")
    def _check(self) -> RandomizationSpec:
        _ordered(self.foot_friction, "foot_friction")
        for axis, r in zip("xyz", self.torso_com_offset, strict=True):
            _ordered(r, f"torso_com_offset.{axis}")
        _ordered(self.push.interval_s, "push.interval_s")
        return self


class NoiseSpec(Spec):
    """Uniform observation noise on the proprioceptive vector p_t (half-widths)."""

    enabled: bool = True
    base_ang_vel: float = Field(0.2, ge=0)
    projected_gravity: float = Field(0.05, ge=0)
    joint_pos: float = Field(0.01, ge=0)
    joint_vel: float = Field(0.5, ge=0)
