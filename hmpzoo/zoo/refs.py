"""Checkpoint references, as users write them in specs and on the command line.

    hmp-rt-g1-amp                          a zoo id (zoo/hmp-rt-g1-amp.yaml); `zoo:hmp-rt-g1-amp` also works
    hf://org/repo@<40-hex>                 a Hub repository at a commit (its root holds the checkpoint)
    hf://org/repo@<40-hex>/policies/vel    a folder inside it
    hf://org/repo@<40-hex>/model.safetensors   a file: the checkpoint is the folder holding it
    ./runs/velocity/checkpoint             a local folder (or its config.json / model.safetensors)

`parse_ref` only reads the text; `resolve` makes the checkpoint folder exist
locally (verifying hashes) and returns it. Hub revisions must be commits: a branch
or tag name moves, so `hf://org/repo@main/...` is refused.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from hmpzoo.utils.files import sha256_file
from hmpzoo.zoo import hub, registry
from hmpzoo.zoo.manifest import ID_RE, REPO_RE, FileEntry, ZooError, is_commit, safe_relpath

CHECKPOINT_FILES = ("config.json", "model.safetensors")
_HF = re.compile(r"^hf://(?P<repo>[^/@]+/[^/@]+)(?:@(?P<rev>[^/]*))?(?:/(?P<path>.*))?$")


class RefError(ZooError):
    """A checkpoint reference that cannot be parsed or resolved."""


@dataclass(frozen=True)
class ZooRef:
    """A checkpoint named by its zoo id."""

    id: str

    def __str__(self) -> str:
        return self.id


@dataclass(frozen=True)
class HubRef:
    """A checkpoint in a Hub repository at a pinned commit; `subfolder` is "" for the repo root."""

    repo: str
    revision: str
    subfolder: str = ""

    def __str__(self) -> str:
        return f"hf://{self.repo}@{self.revision}" + (f"/{self.subfolder}" if self.subfolder else "")


@dataclass(frozen=True)
class LocalRef:
    """A checkpoint folder on this machine."""

    path: Path

    def __str__(self) -> str:
        return str(self.path)


Ref = ZooRef | HubRef | LocalRef


def parse_ref(text: str | os.PathLike[str], *, zoo: str | os.PathLike[str] | None = None) -> Ref:
    """Read a reference: `hf://...`, `zoo:ID`, an existing path, or a zoo id (in that order)."""
    if isinstance(text, os.PathLike):
        return _local(Path(text))
    s = text.strip()
    if s.startswith("hf://"):
        return _parse_hf(s)
    if s.startswith("zoo:"):
        return ZooRef(registry.get(s[4:], zoo).id)
    if "://" in s:
        raise RefError(f"{s}: unknown scheme (expected a zoo id, hf://org/repo@<commit>/path, or a local path)")
    p = Path(s).expanduser()
    if p.exists():
        return _local(p)
    if ID_RE.fullmatch(s) and "/" not in s:
        try:
            return ZooRef(registry.get(s, zoo).id)
        except ZooError as e:
            raise RefError(f"{s}: no such file or folder, and {e}") from None
    raise RefError(f"{s}: no such file or folder (nor a zoo id or hf:// reference)")


def _parse_hf(s: str) -> HubRef:
    m = _HF.fullmatch(s)
    if m is None or not REPO_RE.fullmatch(m.group("repo")):
        raise RefError(f"{s}: expected hf://org/repo@<40-hex commit>[/path]")
    rev = m.group("rev")
    if not rev:
        raise RefError(f"{s}: pin a revision: hf://{m.group('repo')}@<40-hex commit>[/path]")
    if not is_commit(rev):
        raise RefError(
            f"{s}: revision {rev!r} is not a 40-hex commit id; branch and tag names move, use the commit they point to"
        )
    path = (m.group("path") or "").strip("/")
    if path:
        try:
            path = safe_relpath(path, "path")
        except ValueError as e:
            raise RefError(f"{s}: {e}") from None
        if path.rsplit("/", 1)[-1] in CHECKPOINT_FILES:
            path = path.rsplit("/", 1)[0] if "/" in path else ""
    return HubRef(m.group("repo"), rev, path)


def _local(p: Path) -> LocalRef:
    if p.is_file():
        if p.name in CHECKPOINT_FILES:
            return LocalRef(p.parent)
        raise RefError(f"{p}: a checkpoint is a folder holding {' + '.join(CHECKPOINT_FILES)}, not {p.name}")
    if not p.exists():
        raise RefError(f"{p}: no such file or folder")
    return LocalRef(p)


def manifest_for(ref: Ref, zoo: str | os.PathLike[str] | None = None) -> registry.ZooEntry | None:
    """The zoo manifest that pins this reference (a zoo id, or a Hub ref with the same repo, commit and folder)."""
    if isinstance(ref, ZooRef):
        return registry.get(ref.id, zoo)
    if isinstance(ref, HubRef):
        for e in registry.find(repo=ref.repo, revision=ref.revision, root=zoo):
            if e.manifest.hub is not None and e.manifest.hub.subfolder == ref.subfolder:
                return e
    return None


def pinned_files(ref: Ref, zoo: str | os.PathLike[str] | None = None) -> list[FileEntry] | None:
    """The files (with sha256) a reference is pinned to by a zoo manifest, or None when no manifest pins it."""
    entry = manifest_for(ref, zoo)
    return list(entry.manifest.files) if entry is not None else None


def resolve(
    ref: Ref | str | os.PathLike[str],
    *,
    offline: bool | None = None,
    endpoint: str | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    zoo: str | os.PathLike[str] | None = None,
) -> Path:
    """The local checkpoint folder for a reference, fetched and verified as needed.

    Zoo ids: the shipped folder or the Hub files, checked against the manifest.
    Hub refs: checked against the manifest that pins them if there is one, else against
    the Hub's own tree listing. Local folders: returned as they are (the strict loader
    checks them when they are read).
    """
    r = ref if isinstance(ref, ZooRef | HubRef | LocalRef) else parse_ref(ref, zoo=zoo)
    if isinstance(r, LocalRef):
        return r.path
    entry = manifest_for(r, zoo)
    if isinstance(r, ZooRef) or entry is not None:
        assert entry is not None
        return registry.pull(entry, offline=offline, endpoint=endpoint, cache_dir=cache_dir)
    folder, _ = hub.snapshot(r.repo, r.revision, r.subfolder, endpoint=endpoint, offline=offline, cache_dir=cache_dir)
    return folder


def checkpoint_hashes(folder: str | os.PathLike[str]) -> dict[str, str]:
    """{file name: sha256} of a checkpoint folder's config.json and model.safetensors."""
    d = Path(folder)
    missing = [n for n in CHECKPOINT_FILES if not (d / n).is_file()]
    if missing:
        raise RefError(f"{d}: no {' and no '.join(missing)}")
    return {n: sha256_file(d / n) for n in CHECKPOINT_FILES}
