"""The zoo registry: the manifests in `zoo/*.yaml`, looked up by id, filtered, and pulled.

The zoo folder is `$HMPZOO_ZOO` when set, else the `zoo/` folder at the root of the
repository this package lives in (`hmpzoo/../zoo`). Each manifest is named after
its id (`zoo/<id>.yaml`); ids are unique.

`pull` turns a manifest into a verified local checkpoint folder: the folder shipped
in the repository (`local:`) when it is present, else the Hub files at the pinned
commit (through the HF cache). Either way every file's size and sha256 is checked.
"""

from __future__ import annotations

import difflib
import os
from dataclasses import dataclass
from pathlib import Path

from hmpzoo.utils.files import sha256_file
from hmpzoo.zoo import hub
from hmpzoo.zoo.manifest import ZooError, ZooManifest, load_manifest, local_dir


@dataclass(frozen=True)
class ZooEntry:
    """A manifest and the file it was read from."""

    path: Path
    manifest: ZooManifest

    @property
    def id(self) -> str:
        """The checkpoint's zoo id."""
        return self.manifest.id

    def local_dir(self) -> Path | None:
        """The shipped folder (`local:`) resolved against the manifest's folder, or None."""
        return local_dir(self.manifest, self.path)


def zoo_dir() -> Path:
    """$HMPZOO_ZOO, else `<repository root>/zoo` (the folder beside the `hmpzoo` package)."""
    env = os.environ.get("HMPZOO_ZOO")
    if env:
        return Path(env).expanduser()
    return Path(__file__).resolve().parents[2] / "zoo"


def list_entries(root: str | os.PathLike[str] | None = None) -> list[ZooEntry]:
    """Every manifest in the zoo folder, sorted by id; refuses a duplicate id or a file named otherwise."""
    folder = Path(root) if root is not None else zoo_dir()
    if not folder.is_dir():
        return []
    entries: list[ZooEntry] = []
    seen: dict[str, Path] = {}
    for path in sorted([*folder.glob("*.yaml"), *folder.glob("*.yml")]):
        m = load_manifest(path)
        if m.id != path.stem:
            raise ZooError(f"{path}: id {m.id!r} differs from the file name; name the file {m.id}.yaml")
        if m.id in seen:
            raise ZooError(f"{path}: id {m.id!r} is already used by {seen[m.id]}")
        seen[m.id] = path
        entries.append(ZooEntry(path, m))
    return sorted(entries, key=lambda e: e.id)


def get(zoo_id: str, root: str | os.PathLike[str] | None = None) -> ZooEntry:
    """The manifest with this id; an unknown id is a ZooError that suggests the closest ones."""
    entries = list_entries(root)
    for e in entries:
        if e.id == zoo_id:
            return e
    ids = [e.id for e in entries]
    hint = difflib.get_close_matches(zoo_id, ids, n=3)
    folder = Path(root) if root is not None else zoo_dir()
    more = f" (did you mean {', '.join(hint)}?)" if hint else f" ({len(ids)} manifests in {folder})"
    raise ZooError(f"unknown zoo id {zoo_id!r}{more}")


def find(
    *,
    kind: str | None = None,
    protocol: str | None = None,
    text: str | None = None,
    repo: str | None = None,
    revision: str | None = None,
    root: str | os.PathLike[str] | None = None,
) -> list[ZooEntry]:
    """Manifests matching every filter given: kind, a protocol result, text in id/description/tags, hub pin."""
    out = []
    for e in list_entries(root):
        m = e.manifest
        if kind is not None and m.kind != kind:
            continue
        if protocol is not None and m.result_for(protocol) is None:
            continue
        if text is not None and text.lower() not in " ".join([m.id, m.description, *m.tags]).lower():
            continue
        if repo is not None and (m.hub is None or m.hub.repo != repo):
            continue
        if revision is not None and (m.hub is None or m.hub.revision != revision):
            continue
        out.append(e)
    return out


def verify_folder(entry: ZooEntry, folder: Path) -> Path:
    """Check every manifest file in a local folder: present, inside it, size and sha256 as pinned."""
    base = folder.resolve()
    for f in entry.manifest.files:
        p = folder / f.path
        if not p.is_file():
            raise ZooError(f"{entry.path}: {p} is missing")
        if not p.resolve().is_relative_to(base):
            raise ZooError(f"{entry.path}: {p} leads outside {base}")
        size = p.stat().st_size
        if size != f.size:
            raise ZooError(f"{p}: {size} bytes, {entry.path.name} pins {f.size}")
        digest = sha256_file(p)
        if digest != f.sha256:
            raise ZooError(f"{p}: sha256 {digest[:16]}... does not match {entry.path.name} ({f.sha256[:16]}...)")
    return folder


def pull(
    entry: ZooEntry | str,
    *,
    offline: bool | None = None,
    endpoint: str | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    prefer_local: bool = True,
    root: str | os.PathLike[str] | None = None,
) -> Path:
    """A verified local folder for a zoo checkpoint: the shipped folder if present, else the Hub."""
    e = get(entry, root) if isinstance(entry, str) else entry
    m = e.manifest
    shipped = e.local_dir()
    if prefer_local and shipped is not None and shipped.is_dir():
        return verify_folder(e, shipped)
    if m.hub is None:
        raise ZooError(f"{e.path}: the shipped folder {shipped} is missing and the manifest names no Hub repo")
    return hub.download(
        m.hub.repo,
        m.hub.revision,
        m.files,
        subfolder=m.hub.subfolder,
        endpoint=endpoint,
        offline=offline,
        cache_dir=cache_dir,
    )
