"""The Hub client against a real HTTP server on 127.0.0.1, through the real `huggingface_hub` library.

`hub_server.HubServer` serves a Hub-shaped repository over sockets (resolve, revision,
tree, and the preupload / commit endpoints). Publishing is tested against the same
server: `push` calls the real `HfApi.create_repo` and `HfApi.create_commit`, the server
stores the commit, and the test pulls the pushed commit back and parses its model card.
The server answers `uploadMode: regular` to preupload, so file bytes travel inside the
commit; the LFS/Xet transfer the real Hub uses for large files is not exercised.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
from hub_server import hf_cache, hub_server, make_checkpoint  # noqa: F401

from hmpzoo.zoo import hub, refs
from hmpzoo.zoo.checkpoint import CheckpointError
from hmpzoo.zoo.manifest import FileEntry, ProtocolResult, is_commit

REPO = "hmpzoo/tiny-hmp"


def entries(files: dict[str, bytes]) -> list[FileEntry]:
    return [FileEntry(path=k, size=len(v), sha256=hashlib.sha256(v).hexdigest()) for k, v in files.items()]


@pytest.fixture
def published(tmp_path, hub_server):  # noqa: F811
    """Two commits of REPO on the server: (files of the first, sha1, files of the second, sha2)."""
    a = make_checkpoint(tmp_path / "a", seed=1)
    sha1 = hub_server.add_commit(REPO, a)
    b = make_checkpoint(tmp_path / "b", seed=2)
    sha2 = hub_server.add_commit(REPO, b)
    return a, sha1, b, sha2


def test_pull_by_revision_gets_that_commit(published, hub_server, hf_cache):  # noqa: F811
    a, sha1, b, sha2 = published
    folder = hub.download(REPO, sha1, entries(a), endpoint=hub_server.url)
    assert folder.name == sha1 and folder.is_relative_to(hf_cache)  # the ordinary HF cache layout
    assert (folder / "model.safetensors").read_bytes() == a["model.safetensors"]
    newer = hub.download(REPO, sha2, entries(b), endpoint=hub_server.url)
    assert (newer / "model.safetensors").read_bytes() == b["model.safetensors"] != a["model.safetensors"]
    assert ("HEAD", f"/{REPO}/resolve/{sha1}/model.safetensors") in hub_server.requests


def test_cached_repull_works_offline_with_the_server_gone(published, hub_server, hf_cache, monkeypatch):  # noqa: F811
    a, sha1, _, _ = published
    first = hub.download(REPO, sha1, entries(a), endpoint=hub_server.url)
    hub_server.stop()
    again = hub.download(REPO, sha1, entries(a), endpoint="http://127.0.0.1:9", offline=True)
    assert again == first
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")  # read at call time, not only at import
    assert hub.is_offline()
    assert hub.download(REPO, sha1, entries(a), endpoint="http://127.0.0.1:9") == first


def test_offline_without_the_file_in_cache_is_a_clear_error(published, hub_server, hf_cache, monkeypatch):  # noqa: F811
    a, sha1, _, _ = published
    with pytest.raises(hub.HubError, match=r"not in the Hugging Face cache .* offline mode is on"):
        hub.download(REPO, sha1, entries(a), endpoint=hub_server.url, offline=True)
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(hub.HubError, match=r"config.json: not in the Hugging Face cache"):
        hub.download(REPO, sha1, entries(a), endpoint=hub_server.url)
    assert hub_server.requests == []  # offline means no request at all


def test_sha_mismatch_is_refused_and_the_bad_file_evicted(published, hub_server, hf_cache):  # noqa: F811
    a, sha1, _, _ = published
    bad = bytearray(a["model.safetensors"])
    bad[-1] ^= 0xFF  # same length, one flipped byte: only the hash can tell
    hub_server.corrupt(REPO, "model.safetensors", bytes(bad))
    with pytest.raises(hub.HubError, match=r"model.safetensors: sha256 .* does not match .* removed it from the cache"):
        hub.download(REPO, sha1, entries(a), endpoint=hub_server.url)
    cached = [p for p in hf_cache.rglob("*") if p.is_file() and p.read_bytes() == bytes(bad)]
    assert cached == []
    assert not (hf_cache / "models--hmpzoo--tiny-hmp" / "snapshots" / sha1 / "model.safetensors").exists()
    hub_server.heal()
    folder = hub.download(REPO, sha1, entries(a), endpoint=hub_server.url)  # fetched again, now good
    assert (folder / "model.safetensors").read_bytes() == a["model.safetensors"]


def test_missing_file_revision_and_repo_are_reported(published, hub_server, hf_cache):  # noqa: F811
    a, sha1, _, _ = published
    extra = [*entries(a), FileEntry(path="extra.json", size=2, sha256="0" * 64)]
    with pytest.raises(hub.HubError, match=rf"extra.json: no such file in {REPO} at revision {sha1}"):
        hub.download(REPO, sha1, extra, endpoint=hub_server.url)
    with pytest.raises(hub.HubError, match=rf"{REPO}: revision f{{40}} not found at http://127.0.0.1"):
        hub.download(REPO, "f" * 40, entries(a), endpoint=hub_server.url)
    with pytest.raises(hub.HubError, match=r"hmpzoo/nope: repository not found"):
        hub.download("hmpzoo/nope", sha1, entries(a), endpoint=hub_server.url)
    with pytest.raises(hub.HubError, match=r"must be a 40-hex commit id; a branch"):
        hub.download(REPO, "main", entries(a), endpoint=hub_server.url)


def test_interrupted_download_leaves_no_half_file(published, hub_server, hf_cache):  # noqa: F811
    a, sha1, _, _ = published
    hub_server.truncate(REPO, "model.safetensors")
    with pytest.raises(hub.HubError, match=r"model.safetensors"):
        hub.download(REPO, sha1, entries(a), endpoint=hub_server.url)
    leftovers = [p.name for p in hf_cache.rglob("*") if p.is_file() and p.stat().st_size > 0]
    half = len(a["model.safetensors"]) // 2
    assert not [p for p in hf_cache.rglob("*") if p.is_file() and p.stat().st_size == half], leftovers
    assert not list(hf_cache.rglob("*.incomplete"))
    assert not (hf_cache / "models--hmpzoo--tiny-hmp" / "snapshots" / sha1 / "model.safetensors").exists()


def test_endpoint_from_environment_at_call_time(published, hub_server, hf_cache, monkeypatch):  # noqa: F811
    a, sha1, _, _ = published
    monkeypatch.setenv("HF_ENDPOINT", hub_server.url)
    assert (hub.download(REPO, sha1, entries(a)) / "config.json").is_file()


def test_hf_ref_without_manifest_is_checked_against_the_tree(tmp_path, hub_server, hf_cache, monkeypatch):  # noqa: F811
    monkeypatch.setenv("HMPZOO_ZOO", str(tmp_path / "empty-zoo"))
    files = make_checkpoint(tmp_path / "c", seed=3)
    sha = hub_server.add_commit(
        "org/policies",
        {f"velocity/{k}": v for k, v in files.items()} | {"x.json": b"{}", "velocity/old.pt": b"\x80\x04."},
    )
    ref = f"hf://org/policies@{sha}/velocity/model.safetensors"
    folder = refs.resolve(ref, endpoint=hub_server.url)
    assert folder.name == "velocity" and (folder / "config.json").read_bytes() == files["config.json"]
    assert not (folder.parent / "x.json").exists()  # only the referenced folder was fetched
    assert not (folder / "old.pt").exists()  # and never a pickle-capable file
    from hmpzoo.zoo.checkpoint import load_pretrained

    assert load_pretrained(folder)[0]["seed"] == 3
    hub_server.stop()
    assert refs.resolve(ref, offline=True) == folder  # offline: checked against the recorded hashes
    target = (folder / "config.json").resolve()
    target.write_bytes(files["config.json"].replace(b"tiny", b"tinx"))  # same size, other bytes
    with pytest.raises(hub.HubError, match=r"config.json: sha256 .* does not match .* removed it from the cache"):
        refs.resolve(ref, offline=True)
    assert not target.exists()


def test_hf_ref_tree_mismatch_is_refused(tmp_path, hub_server, hf_cache, monkeypatch):  # noqa: F811
    monkeypatch.setenv("HMPZOO_ZOO", str(tmp_path / "empty-zoo"))
    files = make_checkpoint(tmp_path / "c", seed=4)
    sha = hub_server.add_commit("org/p", files)
    hub_server.corrupt("org/p", "config.json", files["config.json"].replace(b"tiny", b"tinx"))
    with pytest.raises(hub.HubError, match=r"config.json: content does not match the Hub's listing"):
        refs.resolve(f"hf://org/p@{sha}", endpoint=hub_server.url)


# ----------------------------------------------------------------------------- publishing


def card() -> hub.CardInfo:
    return hub.CardInfo(
        name="tiny-hmp",
        kind="hmp",
        license="apache-2.0",
        results=[
            ProtocolResult(
                protocol="velocity_tracking",
                protocol_version="1",
                metrics={"lin_vel_rmse": 0.46, "fall_rate": 2.1},
                ci95={"lin_vel_rmse": (0.43, 0.49)},
            )
        ],
    )


def test_push_then_pull_the_pinned_commit(tmp_path, hub_server, hf_cache):  # noqa: F811
    from huggingface_hub import ModelCard

    files = make_checkpoint(tmp_path / "ckpt", seed=5)
    res = hub.push(tmp_path / "ckpt", "org/new-hmp", card(), endpoint=hub_server.url, token=False)
    assert is_commit(res.revision)
    assert {f.path: f.sha256 for f in res.files} == {k: hashlib.sha256(v).hexdigest() for k, v in files.items()}
    ops = [(x["key"], x["value"].get("path")) for x in hub_server.commit_payloads[-1] if x["key"] != "header"]
    assert sorted(ops) == [("file", "README.md"), ("file", "config.json"), ("file", "model.safetensors")]
    folder = hub.download("org/new-hmp", res.revision, res.files, endpoint=hub_server.url)
    assert (folder / "model.safetensors").read_bytes() == files["model.safetensors"]
    readme = hub.download(
        "org/new-hmp",
        res.revision,
        [
            FileEntry(
                path="README.md",
                size=len(hub.model_card(card()).encode()),
                sha256=hashlib.sha256(hub.model_card(card()).encode()).hexdigest(),
            )
        ],
        endpoint=hub_server.url,
    )
    parsed = ModelCard.load(readme / "README.md")
    got = {(r.dataset_type, r.metric_type): r.metric_value for r in parsed.data.eval_results}
    assert got == {("velocity_tracking", "lin_vel_rmse"): 0.46, ("velocity_tracking", "fall_rate"): 2.1}
    assert parsed.data.model_name == "tiny-hmp" and "Hybrid Motion Priors" in parsed.data.citation
    assert "@article{belli2025hmp" in parsed.text


def test_push_refuses_a_branch_where_a_commit_is_required(tmp_path, hub_server, hf_cache):  # noqa: F811
    make_checkpoint(tmp_path / "ckpt")
    with pytest.raises(hub.HubError, match=r"parent commit 'main' is not a 40-hex commit id"):
        hub.push(tmp_path / "ckpt", "org/x", card(), parent_commit="main", endpoint=hub_server.url, token=False)
    with pytest.raises(hub.HubError, match=r"is a commit id; commits are made on a branch"):
        hub.push(tmp_path / "ckpt", "org/x", card(), branch="a" * 40, endpoint=hub_server.url, token=False)
    assert hub_server.requests == []  # refused before any request


def test_push_with_a_stale_parent_commit_is_refused(tmp_path, hub_server, hf_cache):  # noqa: F811
    make_checkpoint(tmp_path / "ckpt", seed=1)
    first = hub.push(tmp_path / "ckpt", "org/x", card(), endpoint=hub_server.url, token=False)
    make_checkpoint(tmp_path / "ckpt", seed=2)
    second = hub.push(
        tmp_path / "ckpt", "org/x", card(), parent_commit=first.revision, endpoint=hub_server.url, token=False
    )
    again = hub.push(tmp_path / "ckpt", "org/x", card(), endpoint=hub_server.url, token=False)
    assert again.revision == second.revision  # nothing changed: no new commit, the head is pinned
    make_checkpoint(tmp_path / "ckpt", seed=3)
    with pytest.raises(hub.HubError, match=r"no longer points to"):
        hub.push(tmp_path / "ckpt", "org/x", card(), parent_commit=first.revision, endpoint=hub_server.url, token=False)
    assert hub_server.repos["org/x"].refs["main"] == second.revision


def test_push_refuses_a_pickle_checkpoint(tmp_path, hub_server, hf_cache):  # noqa: F811
    make_checkpoint(tmp_path / "ckpt")
    (tmp_path / "ckpt" / "model.pt").write_bytes(b"\x80\x04K\x01.")
    with pytest.raises(CheckpointError, match=r"pickle"):
        hub.push(tmp_path / "ckpt", "org/x", card(), endpoint=hub_server.url, token=False)
    assert hub_server.requests == []


def test_model_card_front_matter_is_a_model_index():
    import yaml

    text = hub.model_card(card())
    meta = yaml.safe_load(text.split("---\n")[1])
    results = meta["model-index"][0]["results"]
    assert meta["model-index"][0]["name"] == "tiny-hmp"
    assert {m["type"]: m["value"] for r in results for m in r["metrics"]} == {"lin_vel_rmse": 0.46, "fall_rate": 2.1}
    assert meta["library_name"] == "hmpzoo" and meta["license"] == "apache-2.0"
    assert "| velocity_tracking | lin_vel_rmse | 0.46 | [0.43, 0.49] |" in text


def test_cache_dir_follows_hf_home(monkeypatch, tmp_path):
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hfhome"))
    assert hub.hub_cache_dir() == tmp_path / "hfhome" / "hub"
    assert hub.hub_cache_dir(tmp_path / "x") == tmp_path / "x"
    assert isinstance(hub.hub_cache_dir(), Path)
