"""Robot section of a spec."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from hmpzoo.specs.base import Spec


class RobotSpec(Spec):
    """Which G1 model to build and how."""

    name: Literal["g1"] = "g1"
    xml: Path | None = Field(None, description="g1.xml to use instead of mjlab 1.6.0's (else $HMPZOO_G1_XML)")
    physics_only: bool = Field(True, description="drop visual meshes (faster to compile, identical dynamics)")
    self_collisions: bool = Field(True, description="collide the robot's geoms with each other (the paper: on)")
