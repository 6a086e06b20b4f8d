"""Shared test settings: one torch thread (the 2-core CI machine also runs the physics threads); the G1."""

from __future__ import annotations

import pytest
import torch

from hmpzoo.assets.config import RobotSpec
from hmpzoo.assets.robot import Robot
from hmpzoo.sim.config import SimSpec


@pytest.fixture(autouse=True, scope="session")
def _one_torch_thread():
    """torch's intra-op threads compete with MuJoCo's worker threads for the cores: use one."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="session")
def robot() -> Robot:
    """The G1 of the default specs (compiled once; sims copy its model before changing anything)."""
    return Robot.build(RobotSpec(), SimSpec())
