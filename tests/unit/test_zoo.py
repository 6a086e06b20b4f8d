"""Zoo manifests, the registry, checkpoint references, and the `hmpzoo zoo` commands.

Hub downloads here go to the real local HTTP server of `hub_server` (no mock of the client).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import pytest
import typer
from hub_server import hf_cache, hub_server, make_checkpoint  # noqa: F401

from hmpzoo.cli.errors import run_guarded
from hmpzoo.specs.loader import SpecError
from hmpzoo.zoo import refs, registry
from hmpzoo.zoo.manifest import ZooError, dump_manifest, load_manifest

COMMIT = "0123456789abcdef0123456789abcdef01234567"


def manifest_text(
    zoo_id: str,
    files: dict[str, bytes],
    *,
    hub: str | None = None,
    local: str | None = None,
    kind: str = "hmp",
    extra: str = "",
) -> str:
    lines = [
        f"id: {zoo_id}",
        f"kind: {kind}",
        "spec: specs/train/hmp_rt.yaml",
        "training:",
        "  motion_set: synthetic_tiny",
        "  iterations: 10",
        "  machine: 1x CPU",
        "  wall_time_s: 1.5",
        f"  git_commit: {COMMIT}",
    ]
    if hub:
        lines += ["hub:", f"  repo: {hub.split('@')[0]}", f"  revision: {hub.split('@')[1]}"]
    if local:
        lines += [f"local: {local}"]
    lines += ["files:"]
    for k, v in files.items():
        lines += [f"  - path: {k}", f"    size: {len(v)}", f"    sha256: {hashlib.sha256(v).hexdigest()}"]
    return "\n".join(lines) + "\n" + extra


@pytest.fixture
def zoo(tmp_path, monkeypatch):
    """An empty zoo folder named by $HMPZOO_ZOO."""
    d = tmp_path / "zoo"
    d.mkdir()
    monkeypatch.setenv("HMPZOO_ZOO", str(d))
    return d


# ----------------------------------------------------------------------------- manifests


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("path", "../../etc/passwd.json", r"escapes its folder"),
        ("path", "/abs/config.json", r"is absolute"),
        ("path", "weights.pt", r"only .json, .safetensors.* allowed"),
        ("sha256", "abc", r"sha256 must be 64 hex digits"),
    ],
)
def test_bad_file_entries_name_file_and_line(zoo, field, value, message):
    lines = manifest_text("m1", {"config.json": b"{}", "model.safetensors": b"x"}).splitlines()
    idx = lines.index("  - path: config.json") + (2 if field == "sha256" else 0)
    lines[idx] = f"  - path: {value}" if field == "path" else f"    sha256: {value}"
    p = zoo / "m1.yaml"
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(SpecError, match=rf"m1\.yaml:{idx + 1}: files\.0\.{field}: .*{message}"):
        load_manifest(p)


def test_manifest_refuses_branch_revision_missing_weights_and_no_location(zoo):
    files = {"config.json": b"{}", "model.safetensors": b"x"}
    p = zoo / "mx.yaml"
    p.write_text(manifest_text("mx", files, hub="org/r@main"))
    with pytest.raises(SpecError, match=r"hub\.revision: .*'main' is not a 40-hex commit id"):
        load_manifest(p)
    p.write_text(manifest_text("mx", {"config.json": b"{}"}, hub=f"org/r@{COMMIT}"))
    with pytest.raises(SpecError, match=r"a checkpoint needs model.safetensors"):
        load_manifest(p)
    p.write_text(manifest_text("mx", files))
    with pytest.raises(SpecError, match=r"needs `hub:`.*or `local:`"):
        load_manifest(p)
    p.write_text(manifest_text("mx", files, local="../outside"))
    with pytest.raises(SpecError, match=r"local: .*escapes its folder"):
        load_manifest(p)
    p.write_text(manifest_text("mx", files, hub=f"org/r@{COMMIT}", extra="weights_url: http://x\n"))
    with pytest.raises(SpecError, match=r"weights_url: unknown field"):
        load_manifest(p)


def test_manifest_round_trips_through_yaml(zoo):
    p = zoo / "mx.yaml"
    p.write_text(
        manifest_text(
            "mx",
            {"config.json": b"{}", "model.safetensors": b"x"},
            hub=f"org/r@{COMMIT}",
            extra="results:\n  - protocol: codebook\n    metrics: {perplexity: 728.0}\n"
            "    ci95: {perplexity: [700.0, 750.0]}\n",
        )
    )
    m = load_manifest(p)
    assert m.hub.uri() == f"hf://org/r@{COMMIT}" and m.result_for("codebook").ci95["perplexity"] == (700.0, 750.0)
    p.write_text(dump_manifest(m))
    assert load_manifest(p) == m


# ----------------------------------------------------------------------------- registry


def test_registry_lists_finds_and_suggests(zoo):
    files = {"config.json": b"{}", "model.safetensors": b"x"}
    (zoo / "hmp-rt.yaml").write_text(manifest_text("hmp-rt", files, hub=f"org/a@{COMMIT}"))
    (zoo / "vel-rt.yaml").write_text(
        manifest_text(
            "vel-rt", files, hub=f"org/b@{COMMIT}", kind="task_policy", extra="hmp: hmp-rt\ntags: [velocity]\n"
        )
    )
    assert [e.id for e in registry.list_entries()] == ["hmp-rt", "vel-rt"]
    assert [e.id for e in registry.find(kind="task_policy")] == ["vel-rt"]
    assert [e.id for e in registry.find(text="VELOCITY")] == ["vel-rt"]
    assert [e.id for e in registry.find(repo="org/a", revision=COMMIT)] == ["hmp-rt"]
    with pytest.raises(ZooError, match=r"unknown zoo id 'hmp-r' \(did you mean hmp-rt"):
        registry.get("hmp-r")
    (zoo / "other.yaml").write_text(manifest_text("hmp-rt", files, hub=f"org/a@{COMMIT}"))
    with pytest.raises(ZooError, match=r"other.yaml: id 'hmp-rt' differs from the file name"):
        registry.list_entries()


def test_zoo_dir_defaults_to_the_repository_zoo(monkeypatch):
    monkeypatch.delenv("HMPZOO_ZOO", raising=False)
    assert registry.zoo_dir() == Path(__file__).resolve().parents[2] / "zoo"


def test_shipped_checkpoint_is_verified(zoo):
    files = make_checkpoint(zoo / "weights" / "tiny")
    (zoo / "tiny.yaml").write_text(manifest_text("tiny", files, local="weights/tiny"))
    assert refs.resolve("tiny") == zoo / "weights" / "tiny"
    w = zoo / "weights" / "tiny" / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[-1] ^= 1
    w.write_bytes(bytes(data))
    with pytest.raises(ZooError, match=r"model.safetensors: sha256 .* does not match tiny.yaml"):
        refs.resolve("zoo:tiny")


def test_shipped_symlink_out_of_the_folder_is_refused(zoo, tmp_path):
    files = make_checkpoint(tmp_path / "elsewhere")
    (zoo / "weights" / "tiny").mkdir(parents=True)
    (zoo / "weights" / "tiny" / "config.json").write_bytes(files["config.json"])
    (zoo / "weights" / "tiny" / "model.safetensors").symlink_to(tmp_path / "elsewhere" / "model.safetensors")
    (zoo / "tiny.yaml").write_text(manifest_text("tiny", files, local="weights/tiny"))
    with pytest.raises(ZooError, match=r"leads outside"):
        refs.resolve("tiny")


def test_zoo_id_pulls_from_the_hub_when_nothing_is_shipped(zoo, tmp_path, hub_server, hf_cache):  # noqa: F811
    files = make_checkpoint(tmp_path / "c", seed=7)
    sha = hub_server.add_commit("org/tiny", files)
    (zoo / "tiny.yaml").write_text(manifest_text("tiny", files, hub=f"org/tiny@{sha}"))
    folder = refs.resolve("tiny", endpoint=hub_server.url)
    assert (
        folder.name == sha
        and refs.checkpoint_hashes(folder)["model.safetensors"]
        == hashlib.sha256(files["model.safetensors"]).hexdigest()
    )
    # an hf:// reference to the same pinned commit is checked against the manifest, not the tree
    assert refs.resolve(f"hf://org/tiny@{sha}/model.safetensors", endpoint=hub_server.url) == folder
    assert refs.pinned_files(refs.parse_ref(f"hf://org/tiny@{sha}")) is not None


# ----------------------------------------------------------------------------- references


def test_parse_refs(zoo, tmp_path):
    files = {"config.json": b"{}", "model.safetensors": b"x"}
    (zoo / "hmp-rt.yaml").write_text(manifest_text("hmp-rt", files, hub=f"org/a@{COMMIT}"))
    assert refs.parse_ref("hmp-rt") == refs.ZooRef("hmp-rt")
    assert refs.parse_ref(f"hf://org/r@{COMMIT}") == refs.HubRef("org/r", COMMIT, "")
    assert refs.parse_ref(f"hf://org/r@{COMMIT}/a/b/model.safetensors") == refs.HubRef("org/r", COMMIT, "a/b")
    assert str(refs.parse_ref(f"hf://org/r@{COMMIT}/a/b")) == f"hf://org/r@{COMMIT}/a/b"
    make_checkpoint(tmp_path / "ck")
    assert refs.parse_ref(str(tmp_path / "ck" / "config.json")) == refs.LocalRef(tmp_path / "ck")
    with pytest.raises(refs.RefError, match=r"revision 'main' is not a 40-hex commit id"):
        refs.parse_ref("hf://org/r@main/model.safetensors")
    with pytest.raises(refs.RefError, match=r"pin a revision"):
        refs.parse_ref("hf://org/r/model.safetensors")
    with pytest.raises(refs.RefError, match=r"escapes its folder"):
        refs.parse_ref(f"hf://org/r@{COMMIT}/../x")
    with pytest.raises(refs.RefError, match=r"no such file or folder, and unknown zoo id 'hmp-r' \(did you mean"):
        refs.parse_ref("hmp-r")
    (tmp_path / "w.pt").write_bytes(b"\x80\x04.")
    with pytest.raises(refs.RefError, match=r"not w.pt"):
        refs.parse_ref(str(tmp_path / "w.pt"))


# ----------------------------------------------------------------------------- CLI


def cli(args: list[str], monkeypatch) -> int:
    """Run the zoo commands as `hmpzoo` does (user errors: one line, exit 2)."""
    from hmpzoo.cli import zoo as zoo_cli

    app = typer.Typer()
    app.add_typer(zoo_cli.app, name="zoo")
    monkeypatch.setattr("sys.argv", ["hmpzoo", *args])
    return run_guarded(app)


def test_cli_list_show_pull_offline(zoo, tmp_path, hub_server, hf_cache, monkeypatch, capsys):  # noqa: F811
    files = make_checkpoint(tmp_path / "c", seed=8)
    sha = hub_server.add_commit("org/tiny", files)
    (zoo / "tiny.yaml").write_text(manifest_text("tiny", files, hub=f"org/tiny@{sha}"))
    assert cli(["zoo", "list"], monkeypatch) == 0
    assert "tiny" in capsys.readouterr().out
    assert cli(["zoo", "show", "tiny"], monkeypatch) == 0
    assert f"revision: {sha}" in capsys.readouterr().out
    assert cli(["zoo", "pull", "tiny", "--offline"], monkeypatch) == 2
    assert "not in the Hugging Face cache" in capsys.readouterr().err
    assert cli(["zoo", "pull", "tiny", "--endpoint", hub_server.url], monkeypatch) == 0
    folder = Path(capsys.readouterr().out.strip())
    hub_server.stop()
    assert cli(["zoo", "pull", "tiny", "--offline"], monkeypatch) == 0
    assert Path(capsys.readouterr().out.strip()) == folder
    assert cli(["zoo", "show", "nope"], monkeypatch) == 2
    assert capsys.readouterr().err.strip() == "error: unknown zoo id 'nope' (1 manifests in " + str(zoo) + ")"


def test_cli_push_updates_the_manifest(zoo, tmp_path, hub_server, hf_cache, monkeypatch, capsys):  # noqa: F811
    files = make_checkpoint(tmp_path / "c", seed=9)
    (zoo / "tiny.yaml").write_text(
        manifest_text("tiny", {"config.json": b"{}", "model.safetensors": b"old"}, hub=f"org/tiny@{COMMIT}")
    )
    args = [
        "zoo",
        "push",
        str(tmp_path / "c"),
        "--repo",
        "org/tiny",
        "--manifest",
        str(zoo / "tiny.yaml"),
        "--endpoint",
        hub_server.url,
    ]
    assert cli(args, monkeypatch) == 0
    ref = capsys.readouterr().out.strip().splitlines()[-1]
    m = load_manifest(zoo / "tiny.yaml")
    assert ref == m.hub.uri() and m.hub.revision == hub_server.repos["org/tiny"].refs["main"]
    assert m.file("model.safetensors").sha256 == hashlib.sha256(files["model.safetensors"]).hexdigest()
    assert refs.resolve("tiny", endpoint=hub_server.url).name == m.hub.revision
    assert cli([*args, "--parent", "main"], monkeypatch) == 2
    assert "is not a 40-hex commit id" in capsys.readouterr().err
