"""The `eval` spec kind: which protocols to run on which policies, and where to write the results."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field

from hmpzoo.specs.run import RunSpec


class EvalSpec(RunSpec):
    """Score policies on protocols. The env count comes from each protocol, not from `sim.num_envs`."""

    kind: Literal["eval"] = "eval"
    protocols: list[str] = Field(..., min_length=1, description="protocol names (specs/protocols/) or paths")
    policies: list[str] = Field(..., min_length=1, description="policy references: builtin:NAME, zoo id, path")
    out_dir: Path = Field(Path("out"), description="results go to out_dir/name/<protocol>/<policy>/")
    report: bool = Field(True, description="also write report.md and PNG plots")
