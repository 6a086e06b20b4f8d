"""YAML specs: `extends:` inheritance, `--set a.b=c` overrides, errors with file:line: field.

Every value remembers where it came from (file and line, or the override that
set it), so that a pydantic error is reported against the line the user wrote:

    specs/eval/foo.yaml:12: sim.num_envz: unknown field (did you mean num_envs?)
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ValidationError

Loc = tuple[str, int]  # (file or "--set", line)
Key = tuple[str | int, ...]
M = TypeVar("M", bound=BaseModel)


class SpecError(ValueError):
    """A spec the user wrote is wrong; str() is one line naming file, line and field."""


def _compose(node: yaml.Node, path: Key, file: str, locs: dict[Key, Loc]) -> Any:
    locs[path] = (file, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        out: dict[str, Any] = {}
        for k, v in node.value:
            key = yaml.safe_load(yaml.serialize(k))
            if not isinstance(key, str):
                raise SpecError(f"{file}:{k.start_mark.line + 1}: keys must be strings, got {key!r}")
            if key in out:
                raise SpecError(f"{file}:{k.start_mark.line + 1}: {'.'.join(map(str, (*path, key)))}: duplicate key")
            out[key] = _compose(v, (*path, key), file, locs)
        return out
    if isinstance(node, yaml.SequenceNode):
        return [_compose(v, (*path, i), file, locs) for i, v in enumerate(node.value)]
    return yaml.safe_load(yaml.serialize(node))


def _read(path: Path, locs: dict[Key, Loc], seen: tuple[Path, ...] = ()) -> dict[str, Any]:
    path = path.resolve()
    if path in seen:
        raise SpecError(f"{path}: extends itself through {' -> '.join(map(str, seen))}")
    if not path.is_file():
        raise SpecError(f"{path}: no such spec file")
    file = _display(path)
    try:
        node = yaml.compose(path.read_text())
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = f":{mark.line + 1}" if mark else ""
        raise SpecError(f"{file}{line}: not valid YAML: {getattr(e, 'problem', e)}") from None
    own: dict[Key, Loc] = {}
    data = _compose(node, (), file, own) if node is not None else {}
    if not isinstance(data, dict):
        raise SpecError(f"{file}:1: a spec must be a mapping of keys to values")
    base: dict[str, Any] = {}
    parents = data.pop("extends", None)
    for parent in [parents] if isinstance(parents, str) else parents or []:
        base = _merge(base, _read(path.parent / parent, locs, (*seen, path)))
    locs.update({k: v for k, v in own.items() if k[:1] != ("extends",)})
    return _merge(base, data)


def _merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Deep-merge mappings; lists and scalars in `over` replace those in `base`."""
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _display(path: Path) -> str:
    try:
        return str(path.relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def apply_override(data: dict[str, Any], locs: dict[Key, Loc], assignment: str) -> None:
    """Apply one `dotted.key=value` override in place; the value is parsed as YAML."""
    key, sep, raw = assignment.partition("=")
    if not sep or not key:
        raise SpecError(f"--set {assignment}: expected dotted.key=value")
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise SpecError(f"--set {assignment}: {p} is not a mapping")
        node = nxt
    try:
        node[parts[-1]] = yaml.safe_load(raw)
    except yaml.YAMLError:
        raise SpecError(f"--set {assignment}: value is not valid YAML") from None
    path = tuple(parts)
    for k in [k for k in locs if k[: len(path)] == path]:
        del locs[k]
    locs[path] = (f"--set {assignment}", 0)


def read_spec(path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> tuple[dict[str, Any], dict]:
    """Read a YAML spec with its `extends:` chain and overrides: (data, where each key came from)."""
    locs: dict[Key, Loc] = {}
    data = _read(Path(path), locs)
    for o in overrides:
        apply_override(data, locs, o)
    return data, locs


def validate(model: type[M], data: dict[str, Any], locs: dict[Key, Loc], file: str = "<spec>") -> M:
    """Validate data against a model; the first error becomes a one-line SpecError."""
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise SpecError(_describe(e.errors()[0], model, locs, file, data)) from None


def load_spec(model: type[M], path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> M:
    """Read, merge, override and validate a spec file into `model`."""
    data, locs = read_spec(path, overrides)
    return validate(model, data, locs, _display(Path(path).resolve()))


def _describe(err: dict, model: type[BaseModel], locs: dict[Key, Loc], file: str, data: Any = None) -> str:
    loc = _data_path(tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))), data)
    where = _where(loc, locs, file)
    field = ".".join(map(str, loc)) or "(top level)"
    if err["type"] == "extra_forbidden":
        known = _fields_at(model, loc[:-1])
        hint = difflib.get_close_matches(str(loc[-1]), known, n=1)
        msg = "unknown field"
        if hint or known:
            msg += f" (did you mean {hint[0]}?)" if hint else f" (expected one of: {', '.join(known)})"
    elif err["type"] == "missing":
        msg = "required field is missing"
    else:
        msg = err["msg"]
        if "input" in err and err["type"] not in ("model_type", "dict_type") and not isinstance(err["input"], dict):
            msg += f" (got {err['input']!r})"
    return f"{where}: {field}: {msg}"


def _data_path(loc: Key, data: Any) -> Key:
    """The error location as a path through the user's data: drops the tags pydantic adds for
    tagged unions (`sources.0.synthetic.num_clipz` -> `sources.0.num_clipz`)."""
    out: list[str | int] = []
    cur = data
    for i, part in enumerate(loc):
        last = i == len(loc) - 1
        if isinstance(cur, dict) and isinstance(part, str) and part not in cur and not last:
            continue  # a union tag, not a key the user wrote
        out.append(part)
        cur = (
            cur.get(part)
            if isinstance(cur, dict)
            else cur[part]
            if isinstance(cur, list) and isinstance(part, int) and part < len(cur)
            else None
        )
    return tuple(out)


def _where(loc: Key, locs: dict[Key, Loc], file: str) -> str:
    for n in range(len(loc), -1, -1):
        if loc[:n] in locs:
            f, line = locs[loc[:n]]
            return f"{f}:{line}" if line else f
    return file


def _fields_at(model: type[BaseModel], loc: Key) -> list[str]:
    """Names of the fields of the sub-model that `loc` points into, when it can be resolved."""
    cur: Any = model
    for part in loc:
        if isinstance(part, int) or not (isinstance(cur, type) and issubclass(cur, BaseModel)):
            cur = None
            break
        info = cur.model_fields.get(part)
        cur = info.annotation if info else None
        cur = _unwrap(cur)
    if isinstance(cur, type) and issubclass(cur, BaseModel):
        return list(cur.model_fields)
    return []


def _unwrap(tp: Any) -> Any:
    """The BaseModel inside Optional[...]/Annotated[...] unions, if a single one."""
    args = getattr(tp, "__args__", None)
    if isinstance(tp, type) or not args:
        return tp
    models = [a for a in args if isinstance(a, type) and issubclass(a, BaseModel)]
    return models[0] if len(models) == 1 else None
