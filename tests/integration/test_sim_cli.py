"""`hmpzoo sim bench` end to end, as a user runs it (small sizes)."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from hmpzoo.cli.app import app

runner = CliRunner()


def _bench(*args: str) -> dict:
    res = runner.invoke(app, ["sim", "bench", *args, "--json"])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout[res.stdout.index("{") :])


def test_bench_mujoco_json_has_rates_and_machine():
    out = _bench("--backend", "mujoco", "--num-envs", "4", "--steps", "4", "--rounds", "1", "--threads", "2")
    assert out["backend"] == "mujoco" and out["num_envs"] == 4 and out["threads"] == 2
    for key in ("full", "raw", "raw_single", "reference"):
        assert out[key] > 0, key
    assert out["reference"] == pytest.approx(out["raw_single"] * 2)
    assert out["full_vs_reference"] == pytest.approx(out["full"] / out["reference"])
    assert out["machine"]["mujoco"] == "4.0.1" and out["machine"]["cores"] >= 1 and out["machine"]["cpu"]


def test_bench_json_names_the_commit_of_an_unpacked_archive(monkeypatch):
    """Code from `git archive` (the GPU machine) has no .git: the commit comes from HMPZOO_GIT_COMMIT."""
    monkeypatch.setenv("HMPZOO_GIT_COMMIT", "ab" * 20)
    out = _bench("--backend", "mujoco", "--num-envs", "2", "--steps", "2", "--rounds", "1", "--threads", "1")
    assert out["machine"]["git_commit"] == "ab" * 20 and out["machine"]["git_dirty"] is False


def test_bench_table_output():
    res = runner.invoke(app, ["sim", "bench", "-n", "2", "-s", "2", "--rounds", "1"])
    assert res.exit_code == 0, res.output
    assert "raw physics" in res.stdout and "full / raw 1 thread x threads" in res.stdout


@pytest.mark.warp
def test_bench_warp_on_cpu():
    out = _bench("--backend", "warp", "--device", "cpu", "--num-envs", "2", "--steps", "2", "--rounds", "1")
    assert out["backend"] == "warp" and out["device"] == "cpu"
    assert out["raw_single"] is None and out["reference"] == out["raw"] > 0


def test_bench_rejects_mujoco_on_cuda():
    from hmpzoo.cli.errors import UserError

    res = runner.invoke(app, ["sim", "bench", "--backend", "mujoco", "--device", "cuda"])
    assert isinstance(res.exception, UserError) and "runs on the CPU" in str(res.exception)
