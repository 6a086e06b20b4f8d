"""The task spec files (`kind: task`, under specs/tasks/): one model per task, chosen by `name`.

    spec = load_task_spec("specs/tasks/navigation.yaml")      # -> NavigationTaskSpec
    spec = load_task_spec("specs/tasks/velocity.yaml", ["final.vx=[-1, 2]"])

A train spec's `task:` section takes the same keys (`kind: task` may be left out there).
"""

from __future__ import annotations

from pathlib import Path

from hmpzoo.specs.loader import SpecError, read_spec, validate
from hmpzoo.tasks.config import NavigationTaskSpec, RecoveryTaskSpec, VelocityTaskSpec

TASK_SPECS: dict[str, type] = {
    "velocity": VelocityTaskSpec,
    "navigation": NavigationTaskSpec,
    "recovery": RecoveryTaskSpec,
}
TaskSpec = VelocityTaskSpec | NavigationTaskSpec | RecoveryTaskSpec


def load_task_spec(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> TaskSpec:
    """Read a task spec file and validate it as the model its `name:` names. Raises SpecError (one line)."""
    data, locs = read_spec(path, overrides)
    name = data.get("name")
    if name not in TASK_SPECS:
        f, line = locs.get(("name",), (str(path), 1))
        raise SpecError(f"{f}:{line}: name: unknown task {name!r} (expected one of: {', '.join(TASK_SPECS)})")
    return validate(TASK_SPECS[name], data, locs, str(path))
