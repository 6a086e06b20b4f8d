"""The two backends give the same experiment (issue 6 item 5): velocity_tracking on C MuJoCo and on mujoco-warp
(warp's CPU device here; CUDA on a GPU) agree within their 95% confidence intervals.

Both runs draw the same commands and start states (same seeds); the physics differ in precision (float64 vs
float32) and solver details, so the rows are not equal once the PD hold starts to topple (~0.7 s,
tests/unit/test_sim_warp.py), but each aggregate of one run lies within the other's interval.
"""

from __future__ import annotations

import pytest

from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.runner import run_protocol
from hmpzoo.sim.config import SimSpec
from hmpzoo.specs.run import RunSpec

pytestmark = pytest.mark.warp
pytest.importorskip("warp")
pytest.importorskip("mujoco_warp")


def test_velocity_tracking_agrees_between_backends() -> None:
    p = load_protocol("velocity_tracking", ["num_envs=32", "duration_s=3", "bootstrap.n_resamples=1000"])
    runs = {
        backend: run_protocol(p, "builtin:zero_action", RunSpec(sim=SimSpec(backend=backend, device="cpu", threads=1)))
        for backend in ("mujoco", "warp")
    }
    c, w = runs["mujoco"], runs["warp"]
    assert c.provenance.backend == "mujoco" and w.provenance.backend == "warp"
    assert c.tables["episodes"].rows != w.tables["episodes"].rows  # two simulators, not one run twice
    for a, b in zip(c.aggregates, w.aggregates, strict=True):
        assert a.name == b.name and a.n == b.n == 32
        for x, y in ((a, b), (b, a)):
            assert y.ci_low - 1e-9 <= x.value <= y.ci_high + 1e-9, (x.name, x.value, y.ci_low, y.ci_high)
