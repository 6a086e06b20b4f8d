"""Boards on disk: find them, validate their entries, and add new entries (`hmpzoo submit`).

The leaderboards folder is `$HMPZOO_LEADERBOARDS`, else `leaderboards/` at the root
of the repository this package lives in. Paths inside a board (its protocol spec)
are relative to that folder's parent, the repository root.

An entry is refused, and nothing is written, when:

- its result's aggregates do not follow from its rows (checked by `Result` on load),
- its result comes from another task, or another protocol than the board's spec,
- it ranks on a metric its result lacks,
- a checkpoint reference is a local path (nobody else can rerun it) or an
  unpinned Hub reference (`hf://...@main`),
- the sha256 it records for a checkpoint differs from the pinned files (the zoo
  manifest, or an earlier verified Hub download), or the result's provenance says it read
  other weights than the policy's and the HMP's,
- it duplicates an entry: same id, same result rows, or same checkpoints on the same protocol.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.eval.results import Result, ResultError, read_result
from hmpzoo.leaderboard.entry import (
    BOARD_FILE,
    BoardSpec,
    CheckpointRef,
    Entry,
    LeaderboardError,
    load_board,
    now_utc,
    read_entry,
    write_entry,
)
from hmpzoo.specs.loader import SpecError, load_spec
from hmpzoo.zoo import hub, refs
from hmpzoo.zoo.manifest import ZooError

WEIGHTS = "model.safetensors"


def leaderboards_dir() -> Path:
    """$HMPZOO_LEADERBOARDS, else `<repository root>/leaderboards`."""
    env = os.environ.get("HMPZOO_LEADERBOARDS")
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parents[2] / "leaderboards"


@dataclass
class Board:
    """A board folder: its spec, and its entries (path -> Entry) once loaded."""

    folder: Path
    spec: BoardSpec
    entries: dict[Path, Entry] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def entries_dir(self) -> Path:
        return self.folder / "entries"

    def protocol_path(self) -> Path:
        """The board's protocol spec file (relative paths start at the repository root)."""
        return self.folder.parent.parent / self.spec.protocol

    def protocol(self) -> ProtocolSpec | None:
        """The board's protocol spec, or None while the file does not exist (yet)."""
        p = self.protocol_path()
        return load_spec(ProtocolSpec, p) if p.is_file() else None

    def load_entries(self) -> Board:
        """Read every `entries/*.json` (each refused on its own if malformed)."""
        self.entries = {p: read_entry(p) for p in sorted(self.entries_dir.glob("*.json"))}
        return self


def board_names(root: Path | None = None) -> list[str]:
    """The boards under the leaderboards folder (folders holding a leaderboard.yaml)."""
    base = root or leaderboards_dir()
    return sorted(p.parent.name for p in base.glob(f"*/{BOARD_FILE}")) if base.is_dir() else []


def open_board(name: str, root: Path | None = None, *, entries: bool = True) -> Board:
    """Load a board by name (with its entries unless `entries=False`)."""
    base = root or leaderboards_dir()
    folder = base / name
    if not (folder / BOARD_FILE).is_file():
        known = ", ".join(board_names(base)) or "none"
        raise LeaderboardError(f"no leaderboard {name!r} in {base} (boards: {known})")
    b = Board(folder, load_board(folder))
    return b.load_entries() if entries else b


def board_of_entry(path: Path) -> Board:
    """The board an entry file belongs to (`<board>/entries/<id>.json`)."""
    folder = path.resolve().parent.parent
    if path.resolve().parent.name != "entries" or not (folder / BOARD_FILE).is_file():
        raise LeaderboardError(f"{path}: not inside a leaderboard's entries/ folder")
    return Board(folder, load_board(folder)).load_entries()


# ----------------------------------------------------------------------------- validation


def rows_digest(result: Result) -> str:
    """sha256 of a result's rows (all tables, canonical JSON): the same data hashes the same."""
    data = {k: t.model_dump(mode="json") for k, t in sorted(result.tables.items())}
    return hashlib.sha256(json.dumps(data, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def _checkpoint_ref(text: str, what: str) -> refs.Ref:
    try:
        r = refs.parse_ref(text)
    except ZooError as e:
        raise LeaderboardError(f"{what}: {e}") from None
    if isinstance(r, refs.LocalRef):
        raise LeaderboardError(
            f"{what}: {text} is a local path; entries need a zoo id or hf://org/repo@<commit>/path others can fetch"
        )
    return r


def pinned_hashes(r: refs.Ref, cache_dir: str | os.PathLike[str] | None = None) -> dict[str, str] | None:
    """{file: sha256} that a reference is pinned to (zoo manifest, else a verified Hub pull), or None."""
    files = refs.pinned_files(r)
    if files is None and isinstance(r, refs.HubRef):
        files = hub.verified_files(r.repo, r.revision, r.subfolder, cache_dir)
    return None if files is None else {f.path: f.sha256 for f in files}


def _check_checkpoint(cp: CheckpointRef, what: str, cache_dir, warnings: list[str]) -> None:
    r = _checkpoint_ref(cp.ref, what)
    pinned = pinned_hashes(r, cache_dir)
    if pinned is None:
        warnings.append(f"{what}: {cp.ref} is pinned by no zoo manifest and not in the cache; hashes not checked")
        return
    for name, digest in cp.sha256.items():
        if name in pinned and pinned[name] != digest:
            raise LeaderboardError(
                f"{what}: {name} of {cp.ref} has sha256 {digest[:16]}..., the pinned file has {pinned[name][:16]}..."
            )


def _check_provenance(entry: Entry, where: str) -> None:
    """The weights the result says it read must be exactly the entry's policy and HMP weights.

    `Result.provenance.checkpoints` maps a role or file to the sha256 of each weight file
    the run read; its keys are not relied on, only its values.
    """
    read = set(entry.result.provenance.checkpoints.values())
    if not read:
        return
    declared = {"policy": entry.policy} | ({"hmp": entry.hmp} if entry.hmp else {})
    for what, cp in declared.items():
        if cp.sha256[WEIGHTS] not in read:
            raise LeaderboardError(
                f"{where}: {what}: the result was not produced with {cp.ref}'s weights "
                f"({cp.sha256[WEIGHTS][:16]}...); it read {', '.join(sorted(h[:16] + '...' for h in read))}"
            )
    other = read - {cp.sha256[WEIGHTS] for cp in declared.values()}
    if other:
        raise LeaderboardError(
            f"{where}: the result read weights that neither reference holds: "
            f"{', '.join(sorted(h[:16] + '...' for h in other))}"
        )


def validate_entry(
    board: Board,
    entry: Entry,
    *,
    path: Path | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    protocol: ProtocolSpec | None = None,
) -> list[str]:
    """Check an entry against its board and the board's other entries. Raises LeaderboardError; -> warnings."""
    where = str(path) if path is not None else f"{board.name}/{entry.id}"
    warnings: list[str] = []
    res = entry.result
    if entry.leaderboard != board.name:
        raise LeaderboardError(f"{where}: entry is for leaderboard {entry.leaderboard!r}, not {board.name!r}")
    if res.protocol.task != board.spec.task:
        raise LeaderboardError(f"{where}: result is a {res.protocol.task} run; this board ranks {board.spec.task}")
    if protocol is not None and res.protocol.sha256 != protocol.content_hash():
        raise LeaderboardError(
            f"{where}: result ran protocol {res.protocol.name} v{res.protocol.version} "
            f"({res.protocol.sha256[:12]}), the board's is {protocol.name} v{protocol.version} "
            f"({protocol.content_hash()[:12]}); rerun it under {board.spec.protocol}"
        )
    try:
        res.aggregate(board.spec.primary)
    except KeyError:
        raise LeaderboardError(f"{where}: result has no aggregate {board.spec.primary!r} to rank on") from None
    if board.spec.requires_hmp and entry.hmp is None:
        raise LeaderboardError(f"{where}: this board needs the HMP the policy drives (--hmp REF)")
    _check_checkpoint(entry.policy, f"{where}: policy", cache_dir, warnings)
    if entry.hmp is not None:
        _check_checkpoint(entry.hmp, f"{where}: hmp", cache_dir, warnings)
    _check_provenance(entry, where)
    digest = rows_digest(res)
    key = _identity(entry)
    for other_path, other in board.entries.items():
        if path is not None and other_path.resolve() == path.resolve():
            continue
        if other.id == entry.id:
            raise LeaderboardError(f"{where}: duplicate of {other_path}: the id {entry.id!r} is taken")
        if rows_digest(other.result) == digest:
            raise LeaderboardError(f"{where}: duplicate of {other_path}: the same result rows")
        if _identity(other) == key:
            raise LeaderboardError(
                f"{where}: duplicate of {other_path}: the same checkpoints on the same protocol "
                "(delete that entry to replace it)"
            )
    return warnings


def _identity(e: Entry) -> tuple[str, str, str | None]:
    return (e.result.protocol.sha256, e.policy.sha256[WEIGHTS], e.hmp.sha256[WEIGHTS] if e.hmp else None)


# ----------------------------------------------------------------------------- submit


def _slug(text: str) -> str:
    return re.sub(r"[^a-z0-9]+", "-", text.lower()).strip("-")[:40] or "x"


def checkpoint_for(
    text: str,
    what: str,
    *,
    offline: bool | None = None,
    endpoint: str | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
) -> CheckpointRef:
    """A CheckpointRef for a reference: its hashes from the zoo manifest, else from a verified Hub pull."""
    r = _checkpoint_ref(text, what)
    pinned = pinned_hashes(r, cache_dir)
    if pinned is None or not all(k in pinned for k in refs.CHECKPOINT_FILES):
        try:
            folder = refs.resolve(r, offline=offline, endpoint=endpoint, cache_dir=cache_dir)
        except ZooError as e:
            raise LeaderboardError(f"{what}: {e}") from None
        pinned = refs.checkpoint_hashes(folder)
    return CheckpointRef(ref=str(r), sha256={k: pinned[k] for k in refs.CHECKPOINT_FILES})


def submit(
    result_path: str | os.PathLike[str],
    board_name: str,
    submitter: str,
    policy: str,
    hmp: str | None = None,
    *,
    entry_id: str | None = None,
    notes: str = "",
    root: Path | None = None,
    offline: bool | None = None,
    endpoint: str | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
) -> tuple[Path, list[str]]:
    """Validate a result.json as a new entry of `board_name` and write `entries/<id>.json`. -> (path, warnings)."""
    try:
        result = read_result(result_path)
    except ResultError as e:
        raise LeaderboardError(str(e)) from None
    board = open_board(board_name, root)
    try:
        protocol = board.protocol()
    except SpecError as e:
        raise LeaderboardError(f"{board.protocol_path()}: {e}") from None
    kw = dict(offline=offline, endpoint=endpoint, cache_dir=cache_dir)
    pol = checkpoint_for(policy, "policy", **kw)
    hm = checkpoint_for(hmp, "hmp", **kw) if hmp is not None else None
    eid = entry_id or f"{_slug(submitter)}-{_slug(result.label)}-{pol.sha256[WEIGHTS][:8]}"
    entry = Entry(
        id=eid,
        leaderboard=board.name,
        submitter=submitter,
        submitted_utc=now_utc(),
        policy=pol,
        hmp=hm,
        notes=notes,
        result=result,
    )
    path = board.entries_dir / f"{entry.id}.json"
    if path.exists():
        raise LeaderboardError(f"{path}: duplicate: an entry with id {entry.id!r} exists")
    warnings = validate_entry(board, entry, cache_dir=cache_dir, protocol=protocol)
    if protocol is None:
        warnings.append(f"{board.protocol_path()} does not exist: the protocol hash was not checked")
    return write_entry(entry, path), warnings


# ----------------------------------------------------------------------------- check (CI)


def check_all(
    root: Path | None = None, cache_dir: str | os.PathLike[str] | None = None
) -> tuple[int, list[str], list[str]]:
    """Validate every board and entry, and that each README is up to date. -> (entries, errors, warnings)."""
    from hmpzoo.leaderboard.render import readme_path, render_board

    base = root or leaderboards_dir()
    errors: list[str] = []
    warnings: list[str] = []
    n = 0
    for name in board_names(base):
        folder = base / name
        try:
            board = Board(folder, load_board(folder))
            protocol = board.protocol()
        except (SpecError, LeaderboardError) as e:
            errors.append(str(e))
            continue
        if protocol is None:
            warnings.append(f"{folder / BOARD_FILE}: protocol {board.spec.protocol} does not exist yet")
        else:
            names = {m.name: m for m in protocol.metrics}
            for col in [board.spec.primary, *board.spec.columns]:
                if col not in names:
                    errors.append(f"{folder / BOARD_FILE}: {col!r} is not a metric of {board.spec.protocol}")
            if board.spec.primary in names and names[board.spec.primary].direction == "none":
                errors.append(f"{folder / BOARD_FILE}: primary {board.spec.primary!r} has no better direction")
        for p in sorted(board.entries_dir.glob("*.json")):
            try:
                board.entries[p] = read_entry(p)
            except LeaderboardError as e:
                errors.append(str(e))
        good: dict[Path, Entry] = {}
        for p, e in board.entries.items():
            n += 1
            try:
                warnings += validate_entry(
                    Board(folder, board.spec, good), e, path=p, cache_dir=cache_dir, protocol=protocol
                )
                good[p] = e
            except LeaderboardError as err:
                errors.append(str(err))
        board.entries = good
        readme = readme_path(board)
        if not readme.is_file() or readme.read_text(encoding="utf-8") != render_board(board):
            errors.append(f"{readme}: out of date; run `hmpzoo leaderboard render`")
    if not errors:
        from hmpzoo.leaderboard.render import render_index

        index = base / "README.md"
        if not index.is_file() or index.read_text(encoding="utf-8") != render_index(base):
            errors.append(f"{index}: out of date; run `hmpzoo leaderboard render`")
    return n, errors, warnings
