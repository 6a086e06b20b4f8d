"""`hmpzoo leaderboard verify` end to end: a real checkpoint, published, pinned, run, submitted, re-run.

A randomly initialised joint-space policy (`JointPolicy.save_pretrained`) is pushed with `hmpzoo.zoo.hub.push`
to the real local Hub server of `tests/unit/hub_server.py`, pinned by a zoo manifest ($HMPZOO_ZOO) to the
commit and file hashes the push returned, run with `run_protocol` on the mujoco backend under a tiny
velocity-tracking protocol, submitted to a tmp board ($HMPZOO_LEADERBOARDS) and verified with the real runner
(`verify` without `runner=`), which pulls the checkpoint from the Hub again through `run_protocol`.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "unit"))
from hub_server import hf_cache, hub_server  # noqa: E402, F401

from hmpzoo.eval.protocol import ProtocolSpec  # noqa: E402
from hmpzoo.eval.results import Table, make_result, write_result  # noqa: E402
from hmpzoo.eval.runner import run_protocol  # noqa: E402
from hmpzoo.leaderboard import board as lb  # noqa: E402
from hmpzoo.leaderboard.entry import LeaderboardError, entry_json, read_entry  # noqa: E402
from hmpzoo.leaderboard.verify import verify  # noqa: E402
from hmpzoo.models.config import JointPolicySpec  # noqa: E402
from hmpzoo.models.joint_policy import JointPolicy  # noqa: E402
from hmpzoo.specs.loader import load_spec  # noqa: E402
from hmpzoo.specs.run import RunSpec  # noqa: E402
from hmpzoo.zoo import hub  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
COMMIT = "0123456789abcdef0123456789abcdef01234567"
ZOO_ID = "joint-vel-tiny"
HUB_REPO = "org/joint-vel-tiny"
BOARD = "velocity_tiny"


def _publish(tmp: Path, url: str) -> hub.PushResult:
    torch.manual_seed(0)
    spec = JointPolicySpec(hidden_dims=(32, 16), critic_dims=(16,)).expert_spec()
    policy = JointPolicy(spec, obs_dim=93, command_dim=3, action_dim=29)
    policy.contract = {"training": {"task": "velocity (random init, untrained)"}}
    policy.save_pretrained(tmp / "ckpt")
    card = hub.CardInfo(name=ZOO_ID, kind="task_policy", description="random joint-space policy for the verify test")
    return hub.push(tmp / "ckpt", HUB_REPO, card, endpoint=url, token=False)


def _manifest(pushed: hub.PushResult) -> str:
    rows = "".join(f"  - {{path: {f.path}, size: {f.size}, sha256: {f.sha256}}}\n" for f in pushed.files)
    return (
        f"id: {ZOO_ID}\nkind: task_policy\nspec: specs/train/x.yaml\n"
        "training: {motion_set: none, iterations: 0, machine: cpu, wall_time_s: 0, "
        f"git_commit: {COMMIT}}}\nhub: {{repo: {pushed.repo}, revision: {pushed.revision}}}\nfiles:\n{rows}"
    )


def _fresh_cache(d: Path, monkeypatch) -> None:
    """Point the HF and hmpzoo caches at an empty folder, so the next pull goes to the Hub server again."""
    monkeypatch.setenv("HF_HUB_CACHE", str(d / "hf"))
    monkeypatch.setenv("HMPZOO_CACHE", str(d / "hmpzoo"))


def _scaled(result, protocol: ProtocolSpec, factor: float):
    """The same run with every lin_vel_rmse row scaled: rows and aggregates agree, the re-run does not."""
    tables = {}
    for name, t in result.tables.items():
        rows = [dict(r) for r in t.rows]
        for r in rows:
            if r.get("lin_vel_rmse_mps") is not None:
                r["lin_vel_rmse_mps"] *= factor
        tables[name] = Table(columns=t.columns, rows=rows)
    return make_result(protocol, tables, result.provenance, label=result.label, notes=result.notes)


def test_verify_reruns_a_published_checkpoint_and_refuses_tampering(tmp_path, hub_server, hf_cache, monkeypatch):  # noqa: F811
    monkeypatch.setenv("HF_ENDPOINT", hub_server.url)  # run_protocol -> load_policy -> resolve reads it
    root = tmp_path / "repo"
    zoo = root / "zoo"
    zoo.mkdir(parents=True)
    monkeypatch.setenv("HMPZOO_ZOO", str(zoo))
    monkeypatch.setenv("HMPZOO_LEADERBOARDS", str(root / "leaderboards"))

    # (1)+(2) a real checkpoint, pushed to the Hub server and pinned by a zoo manifest
    pushed = _publish(tmp_path, hub_server.url)
    (zoo / f"{ZOO_ID}.yaml").write_text(_manifest(pushed))
    weights = {f.path: f.sha256 for f in pushed.files}

    # (3) a tiny protocol and a board that ranks on it
    proto_path = root / "specs" / "protocols" / "velocity_tiny.yaml"
    proto_path.parent.mkdir(parents=True)
    base = REPO_ROOT / "specs" / "protocols" / "velocity_tracking_cpu64.yaml"
    proto_path.write_text(f"extends: {base}\nname: velocity_tiny\nnum_envs: 2\nduration_s: 0.5\n")
    protocol = load_spec(ProtocolSpec, proto_path)
    (root / "leaderboards" / BOARD).mkdir(parents=True)
    (root / "leaderboards" / BOARD / "leaderboard.yaml").write_text(
        f"name: {BOARD}\ntask: velocity_tracking\nprotocol: specs/protocols/velocity_tiny.yaml\n"
        "primary: lin_vel_rmse\ncolumns: [ang_vel_rmse, fall_rate]\n"
        "tolerance: {rel: 1.0e-6, abs: 1.0e-9, ci_overlap: false}\nrequires_hmp: false\n"
    )

    # (4) run it for real (the policy is fetched from the Hub at the pinned commit and sha256-checked)
    result = run_protocol(protocol, ZOO_ID, RunSpec())
    assert result.provenance.backend == "mujoco"
    assert result.provenance.checkpoints == {"policy/model.safetensors": weights["model.safetensors"]}
    assert any(r == ("GET", f"/{HUB_REPO}/resolve/{pushed.revision}/model.safetensors") for r in hub_server.requests)
    honest = write_result(result, tmp_path / "honest")
    entries = root / "leaderboards" / BOARD / "entries"

    # a result whose rows and aggregates agree with each other but not with what the checkpoint does
    tampered = write_result(_scaled(result, protocol, 1.5), tmp_path / "tampered")
    path, warnings = lb.submit(tampered, BOARD, "mallory", ZOO_ID, entry_id="mallory-tampered")
    assert warnings == [] and path.parent == entries
    before = path.read_bytes()
    with pytest.raises(LeaderboardError, match=r"the re-run disagrees on 1 of \d+ aggregates: lin_vel_rmse"):
        verify(path)
    assert path.read_bytes() == before and read_entry(path).verification is None
    path.unlink()

    # the honest result: submitted, then re-run by verify with the real runner, and recorded
    path, warnings = lb.submit(honest, BOARD, "alice", ZOO_ID, entry_id="alice-honest")
    assert warnings == []
    entry = read_entry(path)
    assert entry.policy.ref == ZOO_ID and entry.policy.sha256 == weights and entry.verification is None
    _fresh_cache(tmp_path / "cache-2", monkeypatch)  # verify must fetch the pinned commit again itself
    seen = len(hub_server.requests)
    v = verify(path)
    assert ("GET", f"/{HUB_REPO}/resolve/{pushed.revision}/model.safetensors") in hub_server.requests[seen:]
    assert v.backend == "mujoco" and v.protocol_sha256 == protocol.content_hash()
    assert v.metrics and all(m.ok for m in v.metrics)
    assert [(m.name, m.rerun) for m in v.metrics] == [(a.name, a.value) for a in result.aggregates]  # same seed
    assert read_entry(path).verification == v

    # an aggregate edited in the entry: refused on load, before anything runs
    data = json.loads(path.read_text())
    agg = next(a for a in data["result"]["aggregates"] if a["name"] == "lin_vel_rmse")
    agg["value"] = agg["value"] / 2
    path.write_text(json.dumps(data))
    with pytest.raises(LeaderboardError, match=r"does not follow from the rows"):
        verify(path)

    # a recorded sha256 that is not the pinned file's: refused, nothing written
    data = json.loads(entry_json(entry))
    data["policy"]["sha256"]["model.safetensors"] = hashlib.sha256(b"other weights").hexdigest()
    path.write_text(json.dumps(data))
    before = path.read_bytes()
    with pytest.raises(LeaderboardError, match=r"model.safetensors of joint-vel-tiny has sha256 .*the pinned file has"):
        verify(path)
    assert path.read_bytes() == before

    # the Hub now serves other bytes for the pinned weights: the re-pull is refused, nothing written
    path.write_text(entry_json(entry))
    _fresh_cache(tmp_path / "cache-3", monkeypatch)
    good = (tmp_path / "ckpt" / "model.safetensors").read_bytes()
    hub_server.corrupt(HUB_REPO, "model.safetensors", bytes(b ^ 0xFF for b in good[:16]) + good[16:])
    with pytest.raises(LeaderboardError, match=r"cannot verify .*: policy: .*sha256 .* does not match the pinned"):
        verify(path)
    assert read_entry(path).verification is None
