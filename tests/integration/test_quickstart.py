"""The README's main job, end to end (slow tier: `python -m pytest -m slow`)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_quickstart_runs_and_is_repeatable(tmp_path: Path) -> None:
    aggregates = []
    for run in ("a", "b"):
        out = tmp_path / run
        r = subprocess.run([sys.executable, "-m", "hmpzoo", "eval", "specs/eval/quickstart.yaml", "--out", str(out)],
                           cwd=ROOT, capture_output=True, text=True)  # fmt: skip
        assert r.returncode == 0, r.stderr
        results = sorted(out.rglob("result.json"))
        assert [p.parent.name for p in results] == ["builtin_hold_current", "builtin_zero_action"]
        aggregates.append([json.loads(p.read_text())["aggregates"] for p in results])
    assert aggregates[0] == aggregates[1]  # mujoco backend: the same spec and seed give the same numbers
