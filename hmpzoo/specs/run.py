"""The run-level spec: what every train or eval run shares (robot, simulation, randomization)."""

from __future__ import annotations

from pydantic import Field

from hmpzoo.assets.config import RobotSpec
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.sim.config import SimSpec
from hmpzoo.specs.base import Spec


class RunSpec(Spec):
    """A simulation run: robot, batched simulation, domain randomization and observation noise."""

    kind: str = Field("run", description="which kind of spec this file is (`hmpzoo spec schema --kind`)")
    name: str = Field("run", description="a short name for logs and output folders")
    description: str = ""
    seed: int = 0
    robot: RobotSpec = RobotSpec()
    sim: SimSpec = SimSpec()
    randomization: RandomizationSpec = RandomizationSpec()
    noise: NoiseSpec = NoiseSpec()
