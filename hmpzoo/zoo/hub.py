"""The Hugging Face Hub client: pinned, verified downloads into the HF cache, and publishing.

Downloads go through `huggingface_hub.hf_hub_download` / `snapshot_download` at a
40-hex commit, into the ordinary HF cache (`$HF_HUB_CACHE`, else `$HF_HOME/hub`,
else `~/.cache/huggingface/hub`), so files other tools fetched are reused. Every
file is hashed after download and on every later use; a mismatch is refused and
the bad file (the snapshot link and its blob) is removed from the cache, so the
next pull fetches it again. `huggingface_hub` itself writes each download to a
temporary file and renames it, so an interrupted download leaves no half file.

Offline: `offline=True` or `HF_HUB_OFFLINE=1` (read at call time, not only at
import) serve from the cache alone; a file the cache lacks is one clear error.
Mirrors: `endpoint=` (else `$HF_ENDPOINT` at call time, else huggingface.co).

Publishing (`push`) commits `config.json`, `model.safetensors` and a model card
(`README.md`, whose YAML front matter carries a `model-index` with the protocol
results, and the citation) in one commit, and returns the 40-hex commit to pin.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath

from hmpzoo.utils.files import sha256_file
from hmpzoo.zoo.manifest import (
    ALLOWED_SUFFIXES,
    PAPER_CITATION,
    REPO_RE,
    FileEntry,
    ProtocolResult,
    ZooError,
    is_commit,
)

CARD_NAME = "README.md"
DEFAULT_ENDPOINT = "https://huggingface.co"
_TRUE = {"1", "true", "yes", "on"}


class HubError(ZooError):
    """A Hub download or upload that failed or was refused; str() is one line for the user."""


# ----------------------------------------------------------------------------- settings read at call time


def hub_cache_dir(cache_dir: str | os.PathLike[str] | None = None) -> Path:
    """The HF hub cache: `cache_dir`, else $HF_HUB_CACHE, else $HF_HOME/hub, else the library default."""
    if cache_dir is not None:
        return Path(cache_dir).expanduser()
    if os.environ.get("HF_HUB_CACHE"):
        return Path(os.environ["HF_HUB_CACHE"]).expanduser()
    if os.environ.get("HF_HOME"):
        return Path(os.environ["HF_HOME"]).expanduser() / "hub"
    from huggingface_hub import constants

    return Path(constants.HF_HUB_CACHE)


def is_offline(offline: bool | None = None) -> bool:
    """`offline` if given True; else whether HF_HUB_OFFLINE is set now (or was at import)."""
    if offline:
        return True
    from huggingface_hub import constants

    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in _TRUE or bool(constants.HF_HUB_OFFLINE)


def endpoint_url(endpoint: str | None = None) -> str:
    """`endpoint`, else $HF_ENDPOINT now, else https://huggingface.co; no trailing slash."""
    return (endpoint or os.environ.get("HF_ENDPOINT") or DEFAULT_ENDPOINT).rstrip("/")


# ----------------------------------------------------------------------------- hashing


def git_blob_sha1(path: str | os.PathLike[str]) -> str:
    """The git object id of a file (what the Hub lists as `oid` for a non-LFS file)."""
    p = Path(path)
    h = hashlib.sha1(b"blob %d\0" % p.stat().st_size)
    with open(p, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _check_commit(repo: str, revision: str) -> None:
    if not REPO_RE.fullmatch(repo):
        raise HubError(f"{repo!r} is not a Hub repository id (org/name)")
    if not is_commit(revision):
        raise HubError(
            f"{repo}@{revision}: revision must be a 40-hex commit id; a branch or tag name moves, "
            "so downloads are pinned to the commit it points to"
        )


def _evict(path: Path) -> None:
    """Remove a cached file: the snapshot entry and, when it is a link, the blob behind it."""
    blob = path.resolve() if path.is_symlink() else None
    path.unlink(missing_ok=True)
    if blob is not None:
        blob.unlink(missing_ok=True)


def _where(repo: str, revision: str, filename: str | None = None) -> str:
    return f"{repo}@{revision[:12]}" + (f"/{filename}" if filename else "")


def _translate(e: Exception, repo: str, revision: str, filename: str | None, endpoint: str, offline: bool) -> HubError:
    """One line for what went wrong talking to the Hub (or not talking to it, offline)."""
    from huggingface_hub import errors as hf

    where = _where(repo, revision, filename)
    if isinstance(e, hf.LocalEntryNotFoundError):
        cache = hub_cache_dir()
        if offline:
            return HubError(
                f"{where}: not in the Hugging Face cache ({cache}) and offline mode is on "
                "(--offline or HF_HUB_OFFLINE=1); pull it once while online"
            )
        return HubError(f"{where}: cannot reach {endpoint} and the file is not in the cache ({cache})")
    if isinstance(e, hf.RepositoryNotFoundError):
        return HubError(f"{repo}: repository not found at {endpoint} (or private)")
    if isinstance(e, hf.RevisionNotFoundError):
        return HubError(f"{repo}: revision {revision} not found at {endpoint}")
    if isinstance(e, hf.RemoteEntryNotFoundError):
        return HubError(f"{where}: no such file in {repo} at revision {revision}")
    if isinstance(e, hf.HfHubHTTPError):
        status = e.response.status_code if e.response is not None else "?"
        return HubError(f"{where}: the Hub at {endpoint} answered HTTP {status}")
    first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
    return HubError(f"{where}: download from {endpoint} failed: {first}")


def _download_errors() -> tuple[type[BaseException], ...]:
    import httpx2
    from huggingface_hub import errors as hf

    return (hf.HfHubHTTPError, hf.EntryNotFoundError, hf.OfflineModeIsEnabled, httpx2.HTTPError, OSError)


# ----------------------------------------------------------------------------- downloads


def download(
    repo: str,
    revision: str,
    files: Sequence[FileEntry],
    *,
    subfolder: str = "",
    endpoint: str | None = None,
    offline: bool | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    token: str | bool | None = None,
) -> Path:
    """Fetch `files` of `repo` at commit `revision` into the HF cache; verify size and sha256.

    Files already cached are served without a network call (and still verified).
    Returns the checkpoint folder inside the cache's snapshot (`.../snapshots/<rev>/<subfolder>`).
    """
    from huggingface_hub import hf_hub_download

    _check_commit(repo, revision)
    off, ep, cache = is_offline(offline), endpoint_url(endpoint), hub_cache_dir(cache_dir)
    root: Path | None = None
    for entry in files:
        name = f"{subfolder}/{entry.path}" if subfolder else entry.path
        try:
            got = Path(
                hf_hub_download(
                    repo,
                    name,
                    revision=revision,
                    endpoint=ep,
                    cache_dir=cache,
                    local_files_only=off,
                    token=token,
                )
            )
        except _download_errors() as e:
            raise _translate(e, repo, revision, name, ep, off) from None
        _verify(got, entry, _where(repo, revision, name))
        root = got.parents[len(PurePosixPath(entry.path).parts) - 1]
    if root is None:
        raise HubError(f"{_where(repo, revision)}: no files to download")
    return root


def _verify(path: Path, entry: FileEntry, where: str) -> None:
    """Refuse (and evict from the cache) a file whose size or sha256 is not the pinned one."""
    size = path.stat().st_size
    if size != entry.size:
        _evict(path)
        raise HubError(f"{where}: {size} bytes, but {entry.size} are pinned; removed it from the cache")
    digest = sha256_file(path)
    if digest != entry.sha256:
        _evict(path)
        raise HubError(
            f"{where}: sha256 {digest[:16]}... does not match the pinned {entry.sha256[:16]}...; "
            "removed it from the cache"
        )


def snapshot(
    repo: str,
    revision: str,
    subfolder: str = "",
    *,
    endpoint: str | None = None,
    offline: bool | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    token: str | bool | None = None,
) -> tuple[Path, list[FileEntry]]:
    """Fetch a checkpoint folder that no manifest describes: every file under `subfolder` at `revision`.

    Only the file kinds a manifest may list are fetched (never a `.pt`, `.bin`, ...).
    Hashes come from the Hub's tree listing (sha256 for LFS files, the git blob id
    otherwise) and are checked after download; the verified sha256s are kept in hmpzoo's
    cache (`$HMPZOO_CACHE`) so that a later offline use is checked against them too.
    Returns (folder, [FileEntry]) with paths relative to the folder.
    """
    _check_commit(repo, revision)
    off, ep, cache = is_offline(offline), endpoint_url(endpoint), hub_cache_dir(cache_dir)
    sub = subfolder.strip("/")
    record = _record_path(cache, repo, revision, sub)
    if off:
        entries = _read_record(record, repo, revision, sub)
        return download(repo, revision, entries, subfolder=sub, offline=True, cache_dir=cache, endpoint=ep), entries
    from huggingface_hub import HfApi, snapshot_download
    from huggingface_hub.hf_api import RepoFile

    api = HfApi(endpoint=ep, token=token)
    prefix = f"{sub}/" if sub else ""
    try:
        listing = [
            f
            for f in api.list_repo_tree(repo, path_in_repo=sub or None, recursive=True, revision=revision)
            if isinstance(f, RepoFile) and f.path.endswith(ALLOWED_SUFFIXES)
        ]
        path = Path(
            snapshot_download(
                repo,
                revision=revision,
                endpoint=ep,
                cache_dir=cache,
                allow_patterns=[f"{prefix}*{suffix}" for suffix in ALLOWED_SUFFIXES],
                token=token,
            )
        )
    except _download_errors() as e:
        raise _translate(e, repo, revision, sub or None, ep, off) from None
    folder = path / sub if sub else path
    entries: list[FileEntry] = []
    for f in listing:
        local = path / f.path
        where = _where(repo, revision, f.path)
        if f.lfs is not None:
            ok, digest = sha256_file(local) == f.lfs.sha256, f.lfs.sha256
        else:
            ok, digest = git_blob_sha1(local) == f.blob_id, None
        if not ok or local.stat().st_size != f.size:
            _evict(local)
            raise HubError(f"{where}: content does not match the Hub's listing; removed it from the cache")
        rel = f.path[len(sub) + 1 :] if sub else f.path
        entries.append(FileEntry(path=rel, size=f.size, sha256=digest or sha256_file(local)))
    if not entries:
        raise HubError(f"{_where(repo, revision, sub or None)}: no checkpoint files there")
    _write_record(record, entries)
    return folder, entries


def verified_files(
    repo: str, revision: str, subfolder: str = "", cache_dir: str | os.PathLike[str] | None = None
) -> list[FileEntry] | None:
    """The files (with sha256) an earlier `snapshot` of this folder verified, or None if never pulled here."""
    path = _record_path(hub_cache_dir(cache_dir), repo, revision, subfolder.strip("/"))
    return _read_record(path, repo, revision, subfolder) if path.is_file() else None


def _record_path(cache: Path, repo: str, revision: str, sub: str) -> Path:
    """Where the verified hashes of a snapshot are kept: hmpzoo's cache, keyed by the HF cache it checked."""
    from hmpzoo.paths import cache_dir

    which = hashlib.sha256(str(cache.resolve()).encode()).hexdigest()[:16]
    safe = sub.replace("/", "--") or "_root"
    return cache_dir() / "hub-verified" / which / repo.replace("/", "--") / revision / f"{safe}.json"


def _write_record(path: Path, entries: list[FileEntry]) -> None:
    import json

    from hmpzoo.utils.files import atomic_write_bytes

    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, json.dumps([e.model_dump() for e in entries], indent=1).encode())


def _read_record(path: Path, repo: str, revision: str, sub: str) -> list[FileEntry]:
    import json

    if not path.is_file():
        raise HubError(
            f"{_where(repo, revision, sub or None)}: not in the Hugging Face cache and offline mode is on "
            "(--offline or HF_HUB_OFFLINE=1); pull it once while online"
        )
    try:
        return [FileEntry.model_validate(e) for e in json.loads(path.read_text())]
    except ValueError as e:
        raise HubError(f"{path}: damaged verification record ({e}); pull again while online") from None


# ----------------------------------------------------------------------------- model card


@dataclass
class CardInfo:
    """What the model card says: name, kind, results, citation, license, free text."""

    name: str
    kind: str = "hmp"
    results: list[ProtocolResult] = field(default_factory=list)
    citation: str = PAPER_CITATION
    license: str | None = None
    description: str = ""
    tags: list[str] = field(default_factory=list)


def model_card(info: CardInfo) -> str:
    """README.md text: YAML front matter (model-index with the results, citation) and a short body.

    The front matter is written by `huggingface_hub.ModelCardData`, so the Hub and
    `huggingface_hub.ModelCard.load` parse it back into `EvalResult`s.
    """
    from huggingface_hub import EvalResult, ModelCardData

    eval_results = [
        EvalResult(
            task_type="reinforcement-learning",
            task_name="Humanoid locomotion",
            dataset_type=r.protocol,
            dataset_name=f"hmpzoo {r.protocol} protocol" + (f" v{r.protocol_version}" if r.protocol_version else ""),
            metric_type=metric,
            metric_name=metric,
            metric_value=float(value),
        )
        for r in info.results
        for metric, value in r.metrics.items()
    ]
    data = ModelCardData(
        model_name=info.name,
        library_name="hmpzoo",
        license=info.license,
        tags=["hmpzoo", "humanoid", "unitree-g1", "reinforcement-learning", info.kind, *info.tags],
        eval_results=eval_results or None,
        citation=info.citation,
    )
    rows = "\n".join(
        f"| {r.protocol} | {m} | {v:.6g} |" + (f" [{r.ci95[m][0]:.4g}, {r.ci95[m][1]:.4g}] |" if m in r.ci95 else " |")
        for r in info.results
        for m, v in r.metrics.items()
    )
    table = f"| protocol | metric | value | 95% CI |\n|---|---|---|---|\n{rows}\n" if rows else "No results yet.\n"
    body = (
        f"# {info.name}\n\n{info.description or f'An hmpzoo {info.kind} checkpoint for the Unitree G1.'}\n\n"
        "A checkpoint is `config.json` + `model.safetensors`; load it with hmpzoo "
        "(`hmpzoo zoo pull`, or `hf://<repo>@<commit>` in any spec), which checks every file's sha256.\n\n"
        f"## Results\n\n{table}\n## Citation\n\n```bibtex\n{info.citation.strip()}\n```\n"
    )
    return f"---\n{data.to_yaml()}\n---\n\n{body}"


# ----------------------------------------------------------------------------- publishing


@dataclass
class PushResult:
    """What a push committed: repository, the 40-hex commit, and each file's size and sha256."""

    repo: str
    revision: str
    files: list[FileEntry]
    commit_url: str


def push(
    path: str | os.PathLike[str],
    repo: str,
    card: CardInfo,
    *,
    branch: str = "main",
    parent_commit: str | None = None,
    endpoint: str | None = None,
    token: str | bool | None = None,
    private: bool = False,
    create: bool = True,
    message: str | None = None,
) -> PushResult:
    """Commit a checkpoint folder to `repo` on `branch`: config.json, model.safetensors, README.md.

    The folder is checked first (strict safetensors, no pickles, finite weights).
    `parent_commit`, when given, must be the 40-hex commit the branch points to now
    (the push is refused otherwise, by the Hub); a branch or tag name is refused there.
    Returns the new commit (40 hex), which a manifest pins.
    """
    from huggingface_hub import CommitOperationAdd, HfApi

    from hmpzoo.zoo.checkpoint import CONFIG_NAME, WEIGHTS_NAME, load_pretrained

    if is_offline():
        raise HubError("cannot push while offline mode is on (HF_HUB_OFFLINE=1)")
    if not REPO_RE.fullmatch(repo):
        raise HubError(f"{repo!r} is not a Hub repository id (org/name)")
    if parent_commit is not None and not is_commit(parent_commit):
        raise HubError(
            f"parent commit {parent_commit!r} is not a 40-hex commit id; a branch name is not a commit "
            f"(push onto a branch with --branch, pin its current commit with --parent)"
        )
    if is_commit(branch):
        raise HubError(f"branch {branch!r} is a commit id; commits are made on a branch (e.g. main)")
    root = Path(path)
    load_pretrained(root)  # raises CheckpointError on anything untrustworthy
    files = [FileEntry.of(root, CONFIG_NAME), FileEntry.of(root, WEIGHTS_NAME)]
    card_bytes = model_card(card).encode()
    ep = endpoint_url(endpoint)
    api = HfApi(endpoint=ep, token=token)
    try:
        if create:
            api.create_repo(repo, private=private, exist_ok=True)
        info = api.create_commit(
            repo,
            operations=[
                CommitOperationAdd(CONFIG_NAME, str(root / CONFIG_NAME)),
                CommitOperationAdd(WEIGHTS_NAME, str(root / WEIGHTS_NAME)),
                CommitOperationAdd(CARD_NAME, card_bytes),
            ],
            commit_message=message or f"hmpzoo: publish {card.name}",
            revision=branch,
            parent_commit=parent_commit,
        )
    except _download_errors() as e:
        from huggingface_hub import errors as hf

        if isinstance(e, hf.HfHubHTTPError) and e.response is not None and e.response.status_code == 412:
            raise HubError(f"{repo}: branch {branch} no longer points to {parent_commit}; nothing pushed") from None
        raise _translate(e, repo, branch, None, ep, False) from None
    except ValueError as e:  # the library's own argument and metadata checks
        raise HubError(f"{repo}: {str(e).strip().splitlines()[0]}") from None
    if not is_commit(info.oid):
        raise HubError(f"{repo}: the Hub answered commit {info.oid!r}, not a 40-hex id; cannot pin it")
    return PushResult(repo=repo, revision=info.oid, files=files, commit_url=info.commit_url)
