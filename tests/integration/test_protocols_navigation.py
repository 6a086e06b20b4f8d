"""navigation end to end on the mujoco backend with a built-in policy (tiny size)."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hmpzoo.eval.protocol import load_protocol, protocols_dir
from hmpzoo.eval.runner import run_protocol, write_outputs


def test_navigation_end_to_end(tmp_path: Path) -> None:
    p = load_protocol("navigation", ["num_envs=4", "duration_s=2", "bootstrap.n_resamples=200"])
    result = run_protocol(p, "builtin:zero_action")
    rows = result.tables["episodes"].rows
    assert [r["sequence"] for r in rows] == ["slalom", "circle", "high_curvature", "slalom"]  # round robin
    assert all(r["goals_reached"] == 0 and r["time_to_last_goal_s"] == 0.0 for r in rows)  # goals are >= 2.5 m away
    assert result.aggregate("seconds_per_goal").value is None  # no goal reached: undefined, not 0
    for name in ("mean_speed", "goals_reached", "fall_rate"):
        a = result.aggregate(name)
        assert a.value is not None and math.isfinite(a.value) and a.n == 4, name
    assert result.aggregate("fall_rate").value == 100.0  # a PD hold topples within 2 s
    assert all(0 < r["survived_s"] < 2.0 for r in rows)
    assert write_outputs(result, tmp_path / "nav", report=True, duration_s=p.duration_s).is_file()


def test_goals_next_to_the_robot_are_reached_every_step(tmp_path: Path) -> None:
    # one goal 0.3 m ahead within the 0.5 m reach radius, repeated from the current pose: reached at every step
    # until the fall, so a goal takes exactly one control step
    spec = tmp_path / "nav_near.yaml"
    spec.write_text(
        f"extends: {protocols_dir() / 'navigation.yaml'}\nname: nav_near\nnum_envs: 2\nduration_s: 1.0\n"
        "bootstrap: {n_resamples: 200}\n"
        "navigation:\n  sequences:\n    - {name: near, kind: points, points: [[0.3, 0.0]]}\n"
    )
    result = run_protocol(load_protocol(spec), "builtin:zero_action")
    rows = result.tables["episodes"].rows
    assert all(r["goals_reached"] == 50 and not r["fell"] for r in rows)  # 1 s at 50 Hz, upright all the time
    assert result.aggregate("seconds_per_goal").value == pytest.approx(0.02, rel=1e-6)
    assert all(r["seconds_per_goal_s"] == pytest.approx(0.02, rel=1e-6) for r in rows)
    assert result.aggregate("goals_reached").value == 50.0
