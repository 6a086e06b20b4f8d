"""A real HTTP server on 127.0.0.1 that speaks enough of the Hugging Face Hub for `huggingface_hub`.

Not a mock of the client: the tests drive the real `huggingface_hub` library over real sockets
against this server, which keeps repositories in memory as git-like commits.

Download side (what `hf_hub_download` and `snapshot_download` call):

- `HEAD|GET /{repo}/resolve/{rev}/{file}`: the bytes, with `X-Repo-Commit` (40 hex), `ETag` (the
  git blob sha1, or the sha256 for LFS files), `Content-Length`; honours `Range: bytes=N-`.
- `GET /api/models/{repo}/revision/{rev}`: `{"id", "sha", "siblings"}`.
- `GET /api/models/{repo}/tree/{rev}[/{path}]?recursive=true`: `[{"type": "file", "path", "size",
  "oid", "lfs"?}]`.
- Errors carry `X-Error-Code: RepoNotFound | RevisionNotFound | EntryNotFound`.

Publishing side (what `HfApi.create_repo` and `HfApi.create_commit` / `upload_folder` call):

- `POST /api/repos/create`, `POST /api/validate-yaml`,
- `POST /api/models/{repo}/preupload/{rev}`: every file is answered `uploadMode: "regular"`, so its
  bytes travel base64-encoded inside the commit (no LFS or Xet transfer is implemented),
- `POST /api/models/{repo}/commit/{branch}`: the ndjson commit; a new commit on the branch, refused on
  a commit id (commits are made on branches) or when `parentCommit` is not the branch head.

Faults a test can inject: `corrupt(repo, path, data)` serves other bytes of the same length under the
honest headers; `truncate(repo, path)` sends half the body and then drops the connection (and answers the client's
retries with a 500, so the download fails for good).
"""

from __future__ import annotations

import base64
import hashlib
import json
import re
import threading
from dataclasses import dataclass, field
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qs, unquote, urlsplit

import yaml

COMMIT = re.compile(r"^[0-9a-f]{40}$")
LFS_SUFFIXES = (".safetensors", ".onnx", ".bin")


def git_blob_sha1(data: bytes) -> str:
    """The git object id of a blob: sha1 of `blob <len>\\0<data>`."""
    return hashlib.sha1(b"blob %d\0" % len(data) + data).hexdigest()


def is_lfs(path: str) -> bool:
    """Whether the Hub would store this path in LFS (and name its blob by sha256)."""
    return path.endswith(LFS_SUFFIXES)


def oid(path: str, data: bytes) -> str:
    """The ETag the Hub sends for a file: sha256 for LFS files, else the git blob sha1."""
    return hashlib.sha256(data).hexdigest() if is_lfs(path) else git_blob_sha1(data)


@dataclass
class FakeRepo:
    """A repository: commits (sha → {path: bytes}) and branch refs (name → sha)."""

    commits: dict[str, dict[str, bytes]] = field(default_factory=dict)
    refs: dict[str, str] = field(default_factory=dict)


class HubServer:
    """The Hub-shaped server; start() binds an ephemeral port on 127.0.0.1, `url` is its endpoint."""

    def __init__(self) -> None:
        self.repos: dict[str, FakeRepo] = {}
        self.requests: list[tuple[str, str]] = []  # (method, path) of every request, in order
        self.commit_payloads: list[list[dict]] = []  # the ndjson lines of every commit received
        self._corrupt: dict[tuple[str, str], bytes] = {}
        self._truncate: set[tuple[str, str]] = set()
        self._truncated: set[tuple[str, str]] = set()
        self._lock = threading.Lock()
        self._httpd: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._counter = 0

    # ----- repository content -----

    def add_commit(self, repo: str, files: dict[str, bytes], branch: str = "main") -> str:
        """Commit `files` on top of the branch head (created if missing); return the new 40-hex sha."""
        with self._lock:
            r = self.repos.setdefault(repo, FakeRepo())
            parent = r.refs.get(branch)
            tree = dict(r.commits[parent]) if parent else {}
            tree.update(files)
            return self._commit(r, branch, tree, parent)

    def _commit(self, r: FakeRepo, branch: str, tree: dict[str, bytes], parent: str | None) -> str:
        self._counter += 1
        h = hashlib.sha1(f"{parent}:{self._counter}".encode())
        for p in sorted(tree):
            h.update(p.encode() + b"\0" + tree[p])
        sha = h.hexdigest()
        r.commits[sha] = tree
        r.refs[branch] = sha
        return sha

    def corrupt(self, repo: str, path: str, data: bytes) -> None:
        """Serve `data` instead of the file's bytes (same headers, as a broken mirror would)."""
        self._corrupt[(repo, path)] = data

    def truncate(self, repo: str, path: str) -> None:
        """Send only the first half of the file's bytes, then drop the connection."""
        self._truncate.add((repo, path))

    def heal(self) -> None:
        """Remove every injected fault."""
        self._corrupt.clear()
        self._truncate.clear()
        self._truncated.clear()

    # ----- lifecycle -----

    @property
    def url(self) -> str:
        """The endpoint to pass as `endpoint=`: http://127.0.0.1:PORT."""
        assert self._httpd is not None, "server not started"
        return f"http://127.0.0.1:{self._httpd.server_address[1]}"

    def start(self) -> HubServer:
        """Bind 127.0.0.1 on an ephemeral port and serve in a daemon thread."""
        hub = self

        class Handler(_Handler):
            server_hub = hub

        self._httpd = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop serving and close the socket (later requests fail to connect)."""
        if self._httpd is not None:
            self._httpd.shutdown()
            self._httpd.server_close()
            self._httpd = None

    # ----- request handling helpers -----

    def resolve(self, repo: str, rev: str) -> tuple[FakeRepo | None, str | None]:
        """(repo, commit sha) for a branch name or a commit id; None where absent."""
        r = self.repos.get(repo)
        if r is None:
            return None, None
        if rev in r.refs:
            return r, r.refs[rev]
        if COMMIT.fullmatch(rev) and rev in r.commits:
            return r, rev
        return r, None


class _Handler(BaseHTTPRequestHandler):
    server_hub: HubServer
    protocol_version = "HTTP/1.1"

    def log_message(self, format: str, *args: object) -> None:  # keep test output quiet
        pass

    # ----- responses -----

    def _send(self, status: int, body: bytes = b"", headers: dict[str, str] | None = None) -> None:
        self.send_response(status)
        for k, v in (headers or {}).items():
            self.send_header(k, v)
        self.send_header("Content-Length", str(len(body)))
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj: object, headers: dict[str, str] | None = None) -> None:
        self._send(status, json.dumps(obj).encode(), {"Content-Type": "application/json", **(headers or {})})

    def _error(self, status: int, code: str, message: str, headers: dict[str, str] | None = None) -> None:
        self._json(status, {"error": message}, {"X-Error-Code": code, "X-Error-Message": message, **(headers or {})})

    def _body(self) -> bytes:
        n = int(self.headers.get("Content-Length") or 0)
        return self.rfile.read(n) if n else b""

    # ----- routing -----

    def do_HEAD(self) -> None:
        self._route()

    def do_GET(self) -> None:
        self._route()

    def do_POST(self) -> None:
        self._route()

    def _route(self) -> None:
        hub = self.server_hub
        split = urlsplit(self.path)
        path, query = split.path, parse_qs(split.query)
        with hub._lock:
            hub.requests.append((self.command, path))
        parts = [unquote(p) for p in path.strip("/").split("/")]
        try:
            if parts[:2] == ["api", "repos"] and parts[2:] == ["create"] and self.command == "POST":
                return self._create_repo()
            if parts[:2] == ["api", "validate-yaml"] and self.command == "POST":
                return self._validate_yaml()
            if parts[:2] == ["api", "models"] and len(parts) >= 6:
                repo, op, rev, rest = f"{parts[2]}/{parts[3]}", parts[4], parts[5], "/".join(parts[6:])
                if op == "revision" and self.command == "GET":
                    return self._revision(repo, rev)
                if op == "tree" and self.command == "GET":
                    return self._tree(repo, rev, rest, query.get("recursive", ["false"])[0] == "true")
                if op == "preupload" and self.command == "POST":
                    return self._preupload(repo, rev)
                if op == "commit" and self.command == "POST":
                    return self._commit(repo, rev)
            if len(parts) >= 5 and parts[2] == "resolve" and self.command in ("GET", "HEAD"):
                return self._resolve(f"{parts[0]}/{parts[1]}", parts[3], "/".join(parts[4:]))
            self._error(404, "NotFound", f"no route for {self.command} {path}")
        except (BrokenPipeError, ConnectionResetError):
            pass

    # ----- download side -----

    def _lookup(self, repo: str, rev: str) -> tuple[FakeRepo, str] | None:
        r, sha = self.server_hub.resolve(repo, rev)
        if r is None:
            self._error(404, "RepoNotFound", f"Repository {repo} not found")
            return None
        if sha is None:
            self._error(404, "RevisionNotFound", f"Invalid rev id: {rev}")
            return None
        return r, sha

    def _resolve(self, repo: str, rev: str, file: str) -> None:
        found = self._lookup(repo, rev)
        if found is None:
            return
        r, sha = found
        tree = r.commits[sha]
        if file not in tree:
            return self._error(404, "EntryNotFound", f"{file} does not exist on {rev}", {"X-Repo-Commit": sha})
        data = tree[file]
        headers = {"X-Repo-Commit": sha, "ETag": f'"{oid(file, data)}"', "Accept-Ranges": "bytes"}
        if is_lfs(file):
            headers["X-Linked-Size"] = str(len(data))
        served = self.server_hub._corrupt.get((repo, file), data)
        start = 0
        m = re.fullmatch(r"bytes=(\d+)-", self.headers.get("Range", ""))
        if m and self.command == "GET":
            start = int(m.group(1))
        if (repo, file) in self.server_hub._truncate and self.command == "GET":
            if (repo, file) in self.server_hub._truncated:  # the client's retry finds the mirror down
                return self._error(500, "InternalError", "mirror went away")
            self.server_hub._truncated.add((repo, file))
            self.send_response(200)
            for k, v in headers.items():
                self.send_header(k, v)
            self.send_header("Content-Length", str(len(served)))
            self.end_headers()
            self.wfile.write(served[: max(1, len(served) // 2)])
            self.wfile.flush()
            self.close_connection = True
            return
        if start:
            self._send(206, served[start:], {**headers, "Content-Range": f"bytes {start}-{len(served) - 1}"})
        else:
            self._send(200, served, headers)

    def _revision(self, repo: str, rev: str) -> None:
        found = self._lookup(repo, rev)
        if found is None:
            return
        r, sha = found
        self._json(200, {"id": repo, "sha": sha, "siblings": [{"rfilename": p} for p in sorted(r.commits[sha])]})

    def _tree(self, repo: str, rev: str, sub: str, recursive: bool) -> None:
        found = self._lookup(repo, rev)
        if found is None:
            return
        r, sha = found
        out: list[dict] = []
        prefix = f"{sub.strip('/')}/" if sub.strip("/") else ""
        dirs: set[str] = set()
        for p, data in sorted(r.commits[sha].items()):
            if not p.startswith(prefix):
                continue
            rel = p[len(prefix) :]
            if not recursive and "/" in rel:
                dirs.add(prefix + rel.split("/")[0])
                continue
            entry: dict = {"type": "file", "path": p, "size": len(data), "oid": git_blob_sha1(data)}
            if is_lfs(p):
                entry["lfs"] = {"oid": hashlib.sha256(data).hexdigest(), "size": len(data), "pointerSize": 134}
            out.append(entry)
        out.extend({"type": "directory", "path": d, "oid": "0" * 40, "size": 0} for d in sorted(dirs))
        if prefix and not out:
            return self._error(404, "EntryNotFound", f"{sub} does not exist on {rev}")
        self._json(200, out)

    # ----- publishing side -----

    def _create_repo(self) -> None:
        body = json.loads(self._body() or b"{}")
        name, org = body.get("name"), body.get("organization")
        repo = f"{org}/{name}" if org else str(name)
        hub = self.server_hub
        with hub._lock:
            url = f"http://{self.headers.get('Host')}/{repo}"
            if repo in hub.repos:  # the Hub answers 409 and still names the repo's url
                msg = "You already created this model repo"
                return self._json(409, {"error": msg, "url": url}, {"X-Error-Message": msg})
            r = hub.repos[repo] = FakeRepo()
            hub._commit(r, "main", {".gitattributes": b"*.safetensors filter=lfs diff=lfs merge=lfs -text\n"}, None)
        self._json(200, {"url": url, "name": repo})

    def _validate_yaml(self) -> None:
        body = json.loads(self._body() or b"{}")
        content = body.get("content", "")
        m = re.match(r"^---\n(.*?)\n---\n", content, re.S)
        try:
            meta = yaml.safe_load(m.group(1)) if m else None
        except yaml.YAMLError as e:
            return self._json(400, {"errors": [{"message": f"invalid YAML: {e}"}], "warnings": []})
        if not isinstance(meta, dict):
            return self._json(200, {"errors": [], "warnings": [{"message": "empty or missing yaml metadata"}]})
        self._json(200, {"errors": [], "warnings": []})

    def _preupload(self, repo: str, rev: str) -> None:
        found = self._lookup(repo, rev)
        if found is None:
            return
        r, sha = found
        files = json.loads(self._body())["files"]
        tree = r.commits[sha]
        out = [
            {
                "path": f["path"],
                "uploadMode": "regular",
                "shouldIgnore": False,
                "oid": git_blob_sha1(tree[f["path"]]) if f["path"] in tree else None,
            }
            for f in files
        ]
        self._json(200, {"files": out, "commitOid": sha})

    def _commit(self, repo: str, branch: str) -> None:
        hub = self.server_hub
        lines = [json.loads(line) for line in self._body().splitlines() if line.strip()]
        with hub._lock:
            hub.commit_payloads.append(lines)
            r = hub.repos.get(repo)
            if r is None:
                return self._error(404, "RepoNotFound", f"Repository {repo} not found")
            if branch not in r.refs:
                msg = "commits are made on a branch" if COMMIT.fullmatch(branch) else f"no branch {branch}"
                return self._error(400 if COMMIT.fullmatch(branch) else 404, "RevisionNotFound", msg)
            head = r.refs[branch]
            header = next((x["value"] for x in lines if x.get("key") == "header"), {})
            parent = header.get("parentCommit")
            if parent is not None and parent != head:
                return self._error(412, "PreconditionFailed", f"parent commit {parent} is not the head {head}")
            tree = dict(r.commits[head])
            for x in lines:
                key, val = x.get("key"), x.get("value", {})
                if key == "file":
                    tree[val["path"]] = base64.b64decode(val["content"])
                elif key == "deletedFile":
                    tree.pop(val["path"], None)
                elif key == "lfsFile":
                    return self._error(400, "BadRequest", "this server stores no LFS objects")
            sha = hub._commit(r, branch, tree, head)
        host = self.headers.get("Host")
        self._json(200, {"commitUrl": f"http://{host}/{repo}/commit/{sha}", "commitOid": sha, "pullRequestUrl": None})


# ----------------------------------------------------------------------------- pytest fixtures
# Test modules import these by name from hub_server (the import needs a noqa for F401).

import pytest  # noqa: E402


@pytest.fixture
def hub_server():
    """A started HubServer, stopped after the test."""
    server = HubServer().start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def hf_cache(tmp_path, monkeypatch):
    """An empty HF hub cache ($HF_HUB_CACHE) and hmpzoo cache ($HMPZOO_CACHE); offline and endpoint unset."""
    cache = tmp_path / "hf-cache"
    cache.mkdir()
    monkeypatch.setenv("HF_HUB_CACHE", str(cache))
    monkeypatch.setenv("HMPZOO_CACHE", str(tmp_path / "hmpzoo-cache"))
    monkeypatch.delenv("HF_HUB_OFFLINE", raising=False)
    monkeypatch.delenv("HF_ENDPOINT", raising=False)
    monkeypatch.setenv("HF_HUB_DISABLE_PROGRESS_BARS", "1")
    return cache


def make_checkpoint(folder, seed: int = 0) -> dict[str, bytes]:
    """Write a small real checkpoint (config.json + model.safetensors) into `folder`; -> {file: bytes}."""
    from pathlib import Path

    import torch

    from hmpzoo.zoo.checkpoint import save_pretrained

    g = torch.Generator().manual_seed(seed)
    save_pretrained(
        folder,
        {"model": "tiny", "hidden": 8, "seed": seed},
        {"w": torch.randn(8, 4, generator=g), "b": torch.zeros(8)},
    )
    return {n: (Path(folder) / n).read_bytes() for n in ("config.json", "model.safetensors")}
