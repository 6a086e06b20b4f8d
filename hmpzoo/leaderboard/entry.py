"""Leaderboard files: `leaderboards/<name>/leaderboard.yaml` and `entries/<id>.json`.

A board's `leaderboard.yaml` names the protocol its entries were run under, the
metric it ranks on and the columns it shows, and how closely a re-run must agree:

    name: velocity_tracking
    protocol: specs/protocols/velocity_tracking.yaml   # relative to the repository root
    primary: lin_vel_rmse
    columns: [lin_vel_rmse, ang_vel_rmse, fall_rate]
    tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}

An entry is a whole `result.json` (rows, aggregates, provenance) plus who
submitted it and which checkpoints produced it, each with the sha256 of its
`config.json` and `model.safetensors`; `verification` is filled by
`hmpzoo leaderboard verify` once a re-run agreed. Loading an entry re-derives the
result's aggregates from its rows (see `hmpzoo.eval.results.Result`).
"""

from __future__ import annotations

import json
import re
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from hmpzoo.eval.protocol import Task
from hmpzoo.eval.results import Result
from hmpzoo.specs.base import Spec
from hmpzoo.specs.loader import load_spec
from hmpzoo.utils.files import atomic_write_bytes
from hmpzoo.zoo.manifest import ZooError, safe_relpath

ENTRY_SCHEMA = 1
ENTRY_ID = re.compile(r"^[a-z0-9][a-z0-9._-]{2,99}$")
SHA256 = r"^[0-9a-f]{64}$"
BOARD_FILE = "leaderboard.yaml"


class LeaderboardError(ZooError):
    """A leaderboard entry or board that is refused; str() is one line naming the file."""


class Tolerance(Spec):
    """How closely a re-run must reproduce an aggregate: |new - old| <= abs + rel*|old|, or CIs overlap."""

    rel: float = Field(0.05, ge=0)
    abs: float = Field(0.0, ge=0)
    ci_overlap: bool = Field(True, description="also accept a re-run whose 95% CI overlaps the entry's")


class BoardSpec(Spec):
    """`leaderboard.yaml`: one board per protocol."""

    name: str = Field(..., pattern=r"^[a-z0-9_]+$")
    title: str = ""
    description: str = ""
    task: Task
    protocol: str = Field(..., description="the protocol spec entries are run under, relative to the repo root")
    primary: str = Field(..., description="the aggregate entries are ranked on (its direction says which way)")
    columns: list[str] = Field(default_factory=list, description="further aggregates shown in the table")
    tolerance: Tolerance = Tolerance()
    requires_hmp: bool = Field(True, description="entries must name the HMP their policy drives")

    @field_validator("protocol")
    @classmethod
    def _protocol(cls, v: str) -> str:
        return safe_relpath(v, "protocol")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", protected_namespaces=())


class CheckpointRef(_Model):
    """A checkpoint an entry used: its reference (zoo id or hf://...@commit) and its files' sha256."""

    ref: str
    sha256: dict[str, str] = Field(..., description="config.json and model.safetensors -> sha256 hex")

    @field_validator("sha256")
    @classmethod
    def _hashes(cls, v: dict[str, str]) -> dict[str, str]:
        for name in ("config.json", "model.safetensors"):
            if name not in v:
                raise ValueError(f"sha256 of {name} is missing")
        for k, h in v.items():
            if not re.fullmatch(SHA256, h):
                raise ValueError(f"{k}: {h!r} is not a sha256 hex digest")
        return v


class MetricCheck(_Model):
    """One aggregate of a verification re-run against the entry's."""

    name: str
    entry: float | None
    rerun: float | None
    ok: bool


class Verification(_Model):
    """A re-run of the protocol on the entry's checkpoints that agreed within tolerance."""

    verified_utc: str
    hmpzoo_version: str
    backend: str
    device: str
    protocol_sha256: str = Field(..., pattern=SHA256)
    metrics: list[MetricCheck]


class Entry(_Model):
    """A leaderboard entry: a result plus submitter and checkpoint references."""

    schema_version: Literal[1] = ENTRY_SCHEMA
    id: str
    leaderboard: str
    submitter: str = Field(..., min_length=1, max_length=100)
    submitted_utc: str
    policy: CheckpointRef
    hmp: CheckpointRef | None = None
    notes: str = ""
    result: Result
    verification: Verification | None = None

    @field_validator("id")
    @classmethod
    def _id(cls, v: str) -> str:
        if not ENTRY_ID.fullmatch(v):
            raise ValueError("id must be 3 to 100 lower-case letters, digits, '.', '_' or '-'")
        return v


def now_utc() -> str:
    """The current time, ISO 8601 in UTC, to the second."""
    return datetime.now(UTC).isoformat(timespec="seconds")


def load_board(folder: Path) -> BoardSpec:
    """Read `folder/leaderboard.yaml` (file:line errors); its name must be the folder's."""
    spec = load_spec(BoardSpec, folder / BOARD_FILE)
    if spec.name != folder.name:
        raise LeaderboardError(f"{folder / BOARD_FILE}: name {spec.name!r} differs from its folder {folder.name!r}")
    return spec


def _first(e: ValidationError) -> str:
    err = e.errors()[0]
    loc = ".".join(str(p) for p in err["loc"])
    msg = str(err["msg"]).removeprefix("Value error, ")
    return f"{loc}: {msg}" if loc else msg


def read_entry(path: str | Path) -> Entry:
    """Load an entry; a malformed file or a result whose aggregates do not follow from its rows is refused."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise LeaderboardError(f"{p}: cannot read: {e.strerror or e}") from None
    try:
        entry = Entry.model_validate_json(text)
    except ValidationError as e:
        raise LeaderboardError(f"{p}: {_first(e)}") from None
    if entry.id != p.stem:
        raise LeaderboardError(f"{p}: id {entry.id!r} differs from the file name")
    return entry


def entry_json(entry: Entry) -> str:
    """The entry as the JSON committed to the repository (stable key order, one trailing newline)."""
    return json.dumps(entry.model_dump(mode="json"), indent=1, ensure_ascii=False) + "\n"


def write_entry(entry: Entry, path: Path) -> Path:
    """Write an entry atomically (temporary file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, entry_json(entry).encode())
    return path
