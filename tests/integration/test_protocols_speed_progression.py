"""speed_progression end to end on the mujoco backend with a built-in policy (tiny size); the heading controller."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.runner import run_protocol, write_outputs
from hmpzoo.eval.speed_progression import heading_yaw_rate, wrap_angle

SPEEDS = [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]


def test_heading_controller() -> None:
    a = torch.tensor([0.0, math.pi + 0.1, -math.pi - 0.1, 3 * math.pi])
    assert wrap_angle(a).tolist() == pytest.approx([0.0, -math.pi + 0.1, math.pi - 0.1, math.pi], abs=1e-5)
    # heading 0; yaw 0.2 -> turn right at gain * 0.2; yaw -3 -> capped; yaw just past pi turns the short way
    wz = heading_yaw_rate(torch.tensor([0.2, -3.0, math.pi - 0.05]), 0.0, gain=2.0, max_rate=1.0)
    assert wz.tolist() == pytest.approx([-0.4, 1.0, -1.0], abs=1e-5)


def test_speed_progression_end_to_end(tmp_path: Path) -> None:
    # 7 holds of 0.16 s (0.04 s settling: 6 scored steps a hold): the progression ends before a PD hold
    # topples (~1.4 s)
    over = ["num_envs=3", "duration_s=2", "speed_progression.hold_s=0.16", "speed_progression.settle_s=0.04"]
    p = load_protocol("speed_progression", [*over, "bootstrap.n_resamples=200"])
    result = run_protocol(p, "builtin:zero_action")
    speed = result.tables["speed"]
    assert len(speed.rows) == 3 * len(SPEEDS)
    assert sorted({r["v_target_mps"] for r in speed.rows}) == SPEEDS
    for r in speed.rows:
        assert r["scored_s"] == pytest.approx(0.12, abs=1e-6) and not r["fell"]
        assert r["action_rate"] == 0.0  # a = 0 at every step
        assert (
            math.isfinite(r["v_mean_mps"]) and r["lin_vel_rmse_mps"] >= abs(r["v_mean_mps"] - r["v_target_mps"]) - 1e-6
        )
    for name in ("v_mean@0.5", "v_mean@1.5", "v_mean@3.0", "rmse@3.0", "fall_rate@3.0", "action_rate@3.0", "fall_rate"):
        a = result.aggregate(name)
        assert a.value is not None and math.isfinite(a.value) and a.n == 3, name
    assert result.aggregate("rmse@3.0").value > 2.0  # standing still at v* = 3 m/s
    assert result.aggregate("fall_rate@3.0").value == 0.0
    out = write_outputs(result, tmp_path / "sp", report=True, duration_s=p.duration_s)
    assert out.is_file() and (tmp_path / "sp" / "speed_progression.png").is_file()


def test_speed_progression_falls_end_the_scored_steps() -> None:
    # holds of 0.3 s: the PD hold falls during the 5th hold (1.2-1.5 s); later holds have no scored steps
    over = ["num_envs=2", "duration_s=2.1", "speed_progression.hold_s=0.3", "speed_progression.settle_s=0.04"]
    p = load_protocol("speed_progression", [*over, "bootstrap.n_resamples=200"])
    result = run_protocol(p, "builtin:hold_current")
    rows = result.tables["speed"].rows
    assert result.aggregate("fall_rate").value == 100.0 and result.aggregate("fall_rate@3.0").value == 100.0
    at3 = [r for r in rows if r["v_target_mps"] == 3.0]
    assert all(r["v_mean_mps"] is None and r["fell"] for r in at3)
    assert result.aggregate("v_mean@3.0").value is None and result.aggregate("v_mean@3.0").n == 0
    first = [r for r in rows if r["v_target_mps"] == 0.0]
    assert all(not r["fell"] and r["v_mean_mps"] is not None for r in first)
    fell = [[r["fell"] for r in rows if r["env"] == e] for e in range(2)]
    assert all(f == sorted(f) for f in fell)  # once fallen, fallen in every later hold
