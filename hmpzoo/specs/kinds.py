"""Every kind of spec file, by the value of its top-level `kind:` key."""

from __future__ import annotations

from pathlib import Path

from hmpzoo.eval.config import EvalSpec
from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.motion.config import MotionSetSpec
from hmpzoo.specs.base import Spec
from hmpzoo.specs.loader import SpecError, read_spec, validate
from hmpzoo.specs.run import RunSpec
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.distill_config import DistillSpec

SPEC_KINDS: dict[str, type[Spec]] = {
    "run": RunSpec,
    "protocol": ProtocolSpec,
    "motion_set": MotionSetSpec,
    "train": TrainSpec,
    "eval": EvalSpec,
    "distill": DistillSpec,
}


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
    return validate(SPEC_KINDS[kind], data, locs, str(path))
