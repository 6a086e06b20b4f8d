"""Leaderboards: submit, refusals, ranking with confidence intervals, rendering, check, verify.

Each test builds its own repository layout in tmp_path (zoo/, specs/protocols/, leaderboards/)
with real checkpoints (shipped in the zoo folder, verified by sha256) and real `Result`s made
by `hmpzoo.eval.results.make_result` from hand-made per-episode rows.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import typer
import yaml
from hub_server import make_checkpoint

from hmpzoo.cli.errors import run_guarded
from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.eval.results import Column, Provenance, Table, make_result, write_result
from hmpzoo.leaderboard import board as lb
from hmpzoo.leaderboard.entry import LeaderboardError, Tolerance, read_entry
from hmpzoo.leaderboard.ranking import rank_entries
from hmpzoo.leaderboard.render import render_all
from hmpzoo.leaderboard.verify import compare, verify
from hmpzoo.specs.loader import load_spec

COMMIT = "0123456789abcdef0123456789abcdef01234567"
PROTOCOL = {
    "kind": "protocol",
    "name": "velocity_tracking",
    "version": "1",
    "task": "velocity_tracking",
    "num_envs": 32,
    "bootstrap": {"n_resamples": 200},
    "velocity_tracking": {},
    "metrics": [
        {
            "name": "lin_vel_rmse",
            "column": "lin_vel_rmse_mps",
            "definition": "rmse",
            "unit": "m/s",
            "direction": "lower",
        },
        {
            "name": "fall_rate",
            "column": "fell",
            "stat": "rate",
            "definition": "falls",
            "unit": "%",
            "direction": "lower",
        },
    ],
}
BOARD = """name: velocity_tracking
task: velocity_tracking
protocol: specs/protocols/velocity_tracking.yaml
primary: lin_vel_rmse
columns: [fall_rate]
tolerance: {rel: 0.05, abs: 0.0, ci_overlap: true}
"""


def manifest(zoo_id: str, kind: str, files: dict[str, bytes]) -> str:
    rows = "".join(
        f"  - {{path: {k}, size: {len(v)}, sha256: {hashlib.sha256(v).hexdigest()}}}\n" for k, v in files.items()
    )
    return (
        f"id: {zoo_id}\nkind: {kind}\nspec: specs/train/x.yaml\nlocal: weights/{zoo_id}\n"
        "training: {motion_set: synthetic, iterations: 1, machine: cpu, wall_time_s: 1, "
        f"git_commit: {COMMIT}}}\nfiles:\n{rows}"
    )


@pytest.fixture
def repo(tmp_path, monkeypatch):
    """A repository layout: zoo with policies p1, p2 and HMP h1, the protocol, one board."""
    root = tmp_path / "repo"
    zoo = root / "zoo"
    sha = {}
    for i, (zid, kind) in enumerate([("p1", "task_policy"), ("p2", "task_policy"), ("h1", "hmp")]):
        files = make_checkpoint(zoo / "weights" / zid, seed=i)
        (zoo / f"{zid}.yaml").write_text(manifest(zid, kind, files))
        sha[zid] = hashlib.sha256(files["model.safetensors"]).hexdigest()
    (root / "specs" / "protocols").mkdir(parents=True)
    (root / "specs" / "protocols" / "velocity_tracking.yaml").write_text(yaml.safe_dump(PROTOCOL))
    (root / "leaderboards" / "velocity_tracking").mkdir(parents=True)
    (root / "leaderboards" / "velocity_tracking" / "leaderboard.yaml").write_text(BOARD)
    monkeypatch.setenv("HMPZOO_ZOO", str(zoo))
    monkeypatch.setenv("HMPZOO_LEADERBOARDS", str(root / "leaderboards"))
    monkeypatch.setenv("HMPZOO_CACHE", str(tmp_path / "hmpzoo-cache"))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hf-cache"))
    return SimpleNamespace(root=root, sha=sha, boards=root / "leaderboards", tmp=tmp_path)


def protocol(repo) -> ProtocolSpec:
    return load_spec(ProtocolSpec, repo.root / "specs" / "protocols" / "velocity_tracking.yaml")


def result(
    repo, *, mean: float, seed: int = 0, policy: str = "p1", hmp: str = "h1", n: int = 32, spec=None, extra=None
):
    """A velocity-tracking result with n hand-made episodes around `mean` m/s RMSE; -> its result.json path."""
    rng = np.random.default_rng(seed)
    cols = [
        Column(name="env", type="int"),
        Column(name="lin_vel_rmse_mps", type="float", unit="m/s"),
        Column(name="fell", type="bool"),
    ]
    data = {"env": np.arange(n), "lin_vel_rmse_mps": mean + 0.05 * rng.standard_normal(n), "fell": rng.random(n) < 0.05}
    read = {"policy/model.safetensors": repo.sha[policy], "hmp/model.safetensors": repo.sha[hmp]}
    if extra:
        read["other/model.safetensors"] = repo.sha[extra]
    prov = Provenance(
        checkpoints=read,
        hmpzoo_version="0.1.0",
        backend="mujoco",
        device="cpu",
        seeds=[1],
        wall_time_s=1.0,
        dataset="synthetic",
    )
    res = make_result(spec or protocol(repo), {"episodes": Table.from_columns(cols, data)}, prov, label=f"{policy} run")
    out = repo.tmp / f"res-{policy}-{seed}-{mean}"
    return write_result(res, out)


def submit(repo, path, policy="p1", hmp="h1", **kw):
    return lb.submit(path, "velocity_tracking", "alice", policy, hmp, **kw)


# ----------------------------------------------------------------------------- submit and refusals


def test_submit_writes_a_valid_entry_and_check_passes(repo):
    path, warnings = submit(repo, result(repo, mean=0.5))
    assert warnings == [] and path.parent == repo.boards / "velocity_tracking" / "entries"
    e = read_entry(path)
    assert e.policy.ref == "p1" and e.policy.sha256["model.safetensors"] == repo.sha["p1"]
    assert e.hmp.ref == "h1" and e.verification is None
    n, errors, _ = lb.check_all()
    assert n == 1 and errors == [
        f"{repo.boards / 'velocity_tracking' / 'README.md'}: out of date; run `hmpzoo leaderboard render`"
    ]
    render_all()
    assert lb.check_all()[:2] == (1, [])


def test_entry_whose_aggregates_do_not_follow_from_rows_is_refused(repo):
    path, _ = submit(repo, result(repo, mean=0.5))
    data = json.loads(path.read_text())
    agg = next(a for a in data["result"]["aggregates"] if a["name"] == "lin_vel_rmse")
    agg["value"] = 0.1  # a nicer number than the rows give
    path.write_text(json.dumps(data))
    with pytest.raises(
        LeaderboardError, match=r"aggregate 'lin_vel_rmse': stored value 0.1 does not follow from the rows"
    ):
        read_entry(path)
    assert any("does not follow from the rows" in e for e in lb.check_all()[1])
    tampered = result(repo, mean=0.7, seed=5)
    data = json.loads(tampered.read_text())
    data["tables"]["episodes"]["rows"][0]["lin_vel_rmse_mps"] = 9.0  # rows edited, aggregates left alone
    tampered.write_text(json.dumps(data))
    with pytest.raises(LeaderboardError, match=r"does not follow from the rows"):
        submit(repo, tampered, policy="p2")


def test_checkpoint_hash_mismatches_are_refused(repo):
    # the result says it ran p2's weights, the entry claims p1
    with pytest.raises(LeaderboardError, match=r"policy: the result was not produced with p1's weights"):
        submit(repo, result(repo, mean=0.5, policy="p2"), policy="p1")
    with pytest.raises(LeaderboardError, match=r"read weights that neither reference holds"):
        submit(repo, result(repo, mean=0.5, extra="p2"), policy="p1")
    # an entry whose recorded sha256 is not the pinned file's
    path, _ = submit(repo, result(repo, mean=0.5))
    data = json.loads(path.read_text())
    data["policy"]["sha256"]["config.json"] = "0" * 64
    path.write_text(json.dumps(data))
    errors = lb.check_all()[1]
    assert any("config.json of p1 has sha256 0000000000000000..., the pinned file has" in e for e in errors)
    assert list((repo.boards / "velocity_tracking" / "entries").glob("*.json")) == [path]  # nothing else written


def test_duplicates_are_refused(repo):
    res = result(repo, mean=0.5)
    submit(repo, res)
    with pytest.raises(LeaderboardError, match=r"duplicate: an entry with id .* exists"):
        submit(repo, res)
    with pytest.raises(LeaderboardError, match=r"duplicate of .*: the same result rows"):
        submit(repo, res, entry_id="another-name")
    with pytest.raises(LeaderboardError, match=r"duplicate of .*: the same checkpoints on the same protocol"):
        submit(repo, result(repo, mean=0.6, seed=3), entry_id="third-name")
    assert len(list((repo.boards / "velocity_tracking" / "entries").glob("*.json"))) == 1


def test_unreproducible_or_mismatched_submissions_are_refused(repo):
    res = result(repo, mean=0.5)
    with pytest.raises(LeaderboardError, match=r"is a local path; entries need a zoo id or hf://"):
        submit(repo, res, policy=str(repo.root / "zoo" / "weights" / "p1"))
    with pytest.raises(LeaderboardError, match=r"revision 'main' is not a 40-hex commit id"):
        submit(repo, res, policy="hf://org/p@main/model.safetensors")
    with pytest.raises(LeaderboardError, match=r"needs the HMP the policy drives"):
        submit(repo, res, hmp=None)
    other = load_spec(ProtocolSpec, repo.root / "specs" / "protocols" / "velocity_tracking.yaml", ["num_envs=64"])
    with pytest.raises(LeaderboardError, match=r"rerun it under specs/protocols/velocity_tracking.yaml"):
        submit(repo, result(repo, mean=0.5, spec=other))
    with pytest.raises(LeaderboardError, match=r"no leaderboard 'nope' .* \(boards: velocity_tracking\)"):
        lb.submit(res, "nope", "alice", "p1", "h1")


# ----------------------------------------------------------------------------- ranking


def fake(eid: str, value: float, lo: float, hi: float, direction: str = "lower"):
    """An object shaped like an Entry for ranking (id, result.aggregate(name))."""
    agg = SimpleNamespace(value=value, ci_low=lo, ci_high=hi, direction=direction)
    return SimpleNamespace(id=eid, verification=None, result=SimpleNamespace(aggregate=lambda name: agg))


def ranks(entries: dict) -> dict[str, int | None]:
    return {r.entry.id: r.rank for r in rank_entries({Path(k): v for k, v in entries.items()}, "m")}


def test_overlapping_intervals_share_a_rank():
    got = ranks(
        {
            "a": fake("a", 1.0, 0.9, 1.1),
            "b": fake("b", 1.2, 1.05, 1.3),
            "c": fake("c", 2.0, 1.9, 2.1),
            "d": fake("d", 3.0, 2.9, 3.1),
            "e": fake("e", 3.05, 3.0, 3.1),
        }
    )
    assert got == {"a": 1, "b": 1, "c": 3, "d": 4, "e": 4}
    # overlap is made transitive: a~b and b~c put all three together even though a and c do not overlap
    assert set(
        ranks({"a": fake("a", 1.0, 0.9, 1.1), "b": fake("b", 1.3, 1.0, 1.6), "c": fake("c", 1.6, 1.5, 1.7)}).values()
    ) == {1}
    # higher is better flips the order; an entry without a value is unranked
    got = ranks(
        {
            "a": fake("a", 1.0, 0.9, 1.1, "higher"),
            "b": fake("b", 2.0, 1.9, 2.1, "higher"),
            "n": fake("n", None, None, None, "higher"),
        }
    )
    assert got == {"b": 1, "a": 2, "n": None}


def test_show_and_render_rank_real_entries(repo, capsys, monkeypatch):
    submit(repo, result(repo, mean=0.5, policy="p1"))
    submit(repo, result(repo, mean=0.9, policy="p2", seed=1), policy="p2")
    render_all()
    text = (repo.boards / "velocity_tracking" / "README.md").read_text()
    lines = [ln for ln in text.splitlines() if ln.startswith("| ") and "alice" in ln]
    assert [ln.split(" | ")[0] for ln in lines] == ["| 1", "| 2"]
    assert "`p1`" in lines[0] and "lin_vel_rmse (m/s) ↓" in text and "[0." in lines[0]
    assert cli(["leaderboard", "show", "velocity_tracking"], monkeypatch) == 0
    out = capsys.readouterr().out
    assert out.index("p1-run") < out.index("p2-run")


# ----------------------------------------------------------------------------- verify


def test_compare_within_tolerance(repo):
    a = make_result_like(repo, 0.50)
    assert all(c.ok for c in compare(a, make_result_like(repo, 0.51), Tolerance(rel=0.05, ci_overlap=False)))
    far = compare(a, make_result_like(repo, 0.80), Tolerance(rel=0.05, ci_overlap=True))
    assert [c.name for c in far if not c.ok] == ["lin_vel_rmse"]
    near = compare(a, make_result_like(repo, 0.52), Tolerance(rel=0.0, ci_overlap=True))  # CIs overlap
    assert next(c for c in near if c.name == "lin_vel_rmse").ok


def make_result_like(repo, mean: float):
    from hmpzoo.eval.results import read_result

    return read_result(result(repo, mean=mean, seed=11))


def test_verify_refuses_when_the_protocol_changed(repo):
    path, _ = submit(repo, result(repo, mean=0.5))
    spec = repo.root / "specs" / "protocols" / "velocity_tracking.yaml"
    spec.write_text(spec.read_text().replace("num_envs: 32", "num_envs: 16"))
    with pytest.raises(LeaderboardError, match=r"rerun it under|has changed since the entry was run"):
        verify(path)
    assert read_entry(path).verification is None


def test_verify_records_agreement_with_an_injected_runner(repo, monkeypatch, capsys):
    """The recording path of verify, with a runner argument standing in for `run_protocol` (not yet written).

    The runner here rebuilds the rows from the same seed, as a deterministic C MuJoCo re-run would.
    """
    path, _ = submit(repo, result(repo, mean=0.5, seed=2))
    calls = []

    def rerun(spec, policy_ref, run=None):  # the signature of hmpzoo.eval.runner.run_protocol
        calls.append((policy_ref, run.sim.backend))
        from hmpzoo.eval.results import read_result

        return read_result(result(repo, mean=0.5, seed=2, spec=spec))

    v = verify(path, runner=rerun)
    assert calls == [("p1", "mujoco")] and all(m.ok for m in v.metrics)
    assert read_entry(path).verification == v
    render_all()
    assert "| ✓ |" in (repo.boards / "velocity_tracking" / "README.md").read_text()
    with pytest.raises(LeaderboardError, match=r"disagrees on 1 of 2 aggregates: lin_vel_rmse"):
        verify(path, runner=lambda spec, policy_ref, hmp_ref, backend: make_result_like(repo, 2.0))


def test_verify_refuses_checkpoints_changed_on_disk(repo):
    path, _ = submit(repo, result(repo, mean=0.5))
    w = repo.root / "zoo" / "weights" / "h1" / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[-1] ^= 1
    w.write_bytes(bytes(data))
    with pytest.raises(LeaderboardError, match=r"hmp: .*sha256 .* does not match h1.yaml"):
        verify(path, runner=lambda *a, **k: pytest.fail("must not run"))


@pytest.mark.skipif(
    importlib.util.find_spec("hmpzoo.eval.runner") is None,
    reason="hmpzoo.eval.runner.run_protocol (the lead's protocol runner) is not written yet",
)
def test_verify_can_call_the_real_runner():
    from hmpzoo.leaderboard.verify import default_runner, runner_kwargs

    kw = runner_kwargs(default_runner(), "h1", "warp")
    assert kw.get("backend") == "warp" or kw["run"].sim.backend == "warp"


# ----------------------------------------------------------------------------- CLI and the committed boards


def cli(args: list[str], monkeypatch) -> int:
    """Run the commands as `hmpzoo` wires them (user errors: one line, exit 2)."""
    from hmpzoo.cli import leaderboard as lb_cli

    app = typer.Typer()
    app.add_typer(lb_cli.app, name="leaderboard")
    app.command("submit")(lb_cli.submit_cmd)
    monkeypatch.setattr("sys.argv", ["hmpzoo", *args])
    return run_guarded(app)


def test_cli_submit_and_check(repo, monkeypatch, capsys):
    res = result(repo, mean=0.5)
    args = ["submit", str(res), "--leaderboard", "velocity_tracking", "--submitter", "bob", "--policy", "p1"]
    assert cli(args, monkeypatch) == 2
    assert capsys.readouterr().err.strip().endswith("this board needs the HMP the policy drives (--hmp REF)")
    assert cli([*args, "--hmp", "h1"], monkeypatch) == 0
    assert Path(capsys.readouterr().out.strip()).is_file()
    assert cli(["leaderboard", "check"], monkeypatch) == 0  # submit re-rendered the README
    (repo.boards / "velocity_tracking" / "README.md").write_text("edited by hand\n")
    assert cli(["leaderboard", "check"], monkeypatch) == 2
    assert "out of date" in capsys.readouterr().err


def test_committed_leaderboards_validate(monkeypatch):
    monkeypatch.delenv("HMPZOO_LEADERBOARDS", raising=False)
    root = Path(__file__).resolve().parents[2] / "leaderboards"
    assert lb.leaderboards_dir() == root
    assert set(lb.board_names()) >= {
        "velocity_tracking",
        "speed_progression",
        "navigation",
        "recovery",
        "tracking_fidelity",
        "codebook",
    }
    n, errors, _ = lb.check_all()
    assert errors == []
