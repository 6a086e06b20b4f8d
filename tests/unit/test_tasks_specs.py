"""The task spec files under specs/tasks/: each loads as its task's model; the velocity ranges are the paper's."""

from __future__ import annotations

from pathlib import Path

import pytest

from hmpzoo.specs.loader import SpecError
from hmpzoo.tasks.config import NavigationTaskSpec, RecoveryTaskSpec, VelocityTaskSpec
from hmpzoo.tasks.specs import TASK_SPECS, load_task_spec

TASKS = Path(__file__).resolve().parents[2] / "specs" / "tasks"


def test_every_task_spec_file_loads_as_its_model() -> None:
    files = sorted(TASKS.glob("*.yaml"))
    assert {f.stem for f in files} >= set(TASK_SPECS)
    for f in files:
        spec = load_task_spec(f)
        assert isinstance(spec, TASK_SPECS[spec.name]) and spec.kind == "task"


def test_velocity_spec_is_the_papers_curriculum() -> None:
    v = load_task_spec(TASKS / "velocity.yaml")
    assert isinstance(v, VelocityTaskSpec)
    assert (v.final.vx, v.final.vy, v.final.wz) == ((-1.0, 3.0), (-1.0, 1.0), (-3.0, 3.0))
    assert v.initial.vx[0] >= 0 and v.initial.vy == (0.0, 0.0) and v.initial.wz == (0.0, 0.0)  # forward walking
    assert v.curriculum_iterations > 0


def test_navigation_and_recovery_specs() -> None:
    n = load_task_spec(TASKS / "navigation.yaml")
    assert isinstance(n, NavigationTaskSpec) and n.reach_radius_m == 0.5
    r = load_task_spec(TASKS / "recovery.yaml", ["motions=null"])
    assert isinstance(r, RecoveryTaskSpec) and r.fallen_start_share == 0.3 and r.motions is None
    assert [(k.axis, k.speed_mps) for k in r.kicks] == [("sagittal", 5.0), ("lateral", 3.0)]


def test_bad_task_specs_name_the_line(tmp_path: Path) -> None:
    p = tmp_path / "t.yaml"
    p.write_text("kind: task\nname: dancing\n")
    with pytest.raises(SpecError, match=r"t\.yaml:2: name: unknown task 'dancing'"):
        load_task_spec(p)
    p.write_text("kind: task\nname: navigation\ngoals:\n  min_radius_m: 4.0\n  max_radius_m: 2.0\n")
    with pytest.raises(SpecError, match="min_radius_m"):
        load_task_spec(p)
