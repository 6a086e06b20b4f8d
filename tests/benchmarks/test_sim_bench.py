"""pytest-benchmark of the C MuJoCo control step: `pytest tests/benchmarks --benchmark-enable`.

Disabled by default (pyproject's addopts), when each benchmark body runs once as a
smoke test. The issue's target (64 envs, 2 cores: full step >= 70% of the raw
one-thread mj_step rate x threads) is measured by `hmpzoo sim bench`, which
alternates the variants in one process; these benchmarks track each piece.
"""

from __future__ import annotations

import pytest
import torch

from hmpzoo.assets.config import RobotSpec
from hmpzoo.assets.robot import Robot
from hmpzoo.sim.config import SimSpec
from hmpzoo.sim.mujoco_backend import MujocoSim
from hmpzoo.tasks.observations import PROPRIO_DIM, History, proprio_clean

N = 64


@pytest.fixture(scope="module")
def setup():
    spec = SimSpec(num_envs=N)
    robot = Robot.build(RobotSpec(), spec)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # the physics workers own the cores
    sim = MujocoSim(robot, spec)
    targets = torch.as_tensor(robot.nominal_qpos[7:], dtype=torch.float32).expand(N, -1).contiguous()
    yield sim, targets
    sim.close()
    torch.set_num_threads(threads)


def _standing(sim, fn, steps: int = 10):
    """fn x steps from the nominal keyframe (standing, the full contact load)."""

    def setup_():
        sim.reset_nominal(torch.arange(N))
        return (), {}

    def run():
        for _ in range(steps):
            fn()

    return setup_, run


def test_bench_full_step(benchmark, setup):
    sim, targets = setup
    history, last = History(N, 10, PROPRIO_DIM), torch.zeros(N, 29)

    def full():
        sim.step(targets)
        history.push(proprio_clean(sim, last))

    s, run = _standing(sim, full)
    benchmark.pedantic(run, setup=s, rounds=5)


def test_bench_raw_threaded(benchmark, setup):
    sim, targets = setup
    s, run = _standing(sim, lambda: sim.raw_physics_step(targets, parallel=True))
    benchmark.pedantic(run, setup=s, rounds=5)


def test_bench_raw_single_thread(benchmark, setup):
    sim, targets = setup
    s, run = _standing(sim, lambda: sim.raw_physics_step(targets, parallel=False))
    benchmark.pedantic(run, setup=s, rounds=5)
