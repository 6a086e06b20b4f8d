"""Every kind of spec file, by the value of its top-level `kind:` key."""

from __future__ import annotations

import importlib
from pathlib import Path

from hmpzoo.specs.base import Spec
from hmpzoo.specs.loader import SpecError, read_spec, validate

# kind -> "module:Class", imported when a file of that kind is read (keeps `hmpzoo --help` light)
SPEC_KINDS: dict[str, str] = {
    "run": "hmpzoo.specs.run:RunSpec",
    "protocol": "hmpzoo.eval.protocol:ProtocolSpec",
    "motion_set": "hmpzoo.motion.config:MotionSetSpec",
    "train": "hmpzoo.train.config:TrainSpec",
    "eval": "hmpzoo.eval.config:EvalSpec",
    "distill": "hmpzoo.train.distill_config:DistillSpec",
}


def spec_class(kind: str) -> type[Spec]:
    """The pydantic model of a spec kind."""
    module, _, name = SPEC_KINDS[kind].partition(":")
    return getattr(importlib.import_module(module), name)


def load_any(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Spec:
    """Load a spec file as the model its `kind:` names (default `run`)."""
    data, locs = read_spec(path, overrides)
    kind = data.get("kind", "run")
    if kind == "task":  # task specs are picked by their `name:` (tracking, velocity, ...)
        from hmpzoo.tasks.specs import load_task_spec

        return load_task_spec(path, overrides)
    if kind not in SPEC_KINDS:
        f, line = locs.get(("kind",), (str(path), 0))
        raise SpecError(f"{f}:{line}: kind: unknown spec kind {kind!r} (expected one of: {', '.join(SPEC_KINDS)})")
    return validate(spec_class(kind), data, locs, str(path))
