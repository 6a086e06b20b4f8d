"""HMP distillation on the CPU (synthetic motions): the action loss falls, resume continues, specs, CLI."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch

from hmpzoo.cli.errors import UserError
from hmpzoo.models.hmp import HMP
from hmpzoo.specs.kinds import load_any
from hmpzoo.specs.loader import load_spec
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.distill import EXPERT_DIR, HMP_DIR, LOG_FILE, SUMMARY_FILE, distill
from hmpzoo.train.distill_config import DistillSpec
from hmpzoo.train.ppo import train
from hmpzoo.train.state import META_FILE, has_training_state
from hmpzoo.zoo.refs import checkpoint_hashes

ROOT = Path(__file__).resolve().parents[2]
MOTIONS = ROOT / "specs/motions/synthetic_tiny.yaml"


@pytest.fixture(scope="module")
def expert(tmp_path_factory) -> Path:
    """An expert policy folder from one PPO iteration of the smoke spec (weights barely trained, but real)."""
    out = tmp_path_factory.mktemp("expert")
    spec = load_spec(TrainSpec, ROOT / "specs/train/expert_smoke_cpu.yaml",
                     [f"out_dir={out}", "iterations=1", "sim.num_envs=16", "sim.threads=1",
                      f"task.motions={MOTIONS}"])  # fmt: skip
    return train(spec, quiet=True).run_dir / "policy"


def _spec(out: Path, expert: Path, *extra: str) -> DistillSpec:
    return load_spec(DistillSpec, ROOT / "specs/train/hmp_smoke_cpu.yaml",
                     [f"out_dir={out}", f"expert={expert}", "sim.threads=1", f"task.motions={MOTIONS}",
                      "resume_warmup_s=0.1", *extra])  # fmt: skip


def _rows(run: Path) -> list[dict]:
    with open(run / LOG_FILE, newline="") as f:
        return list(csv.DictReader(f))


def test_action_loss_falls_and_resume_continues(tmp_path: Path, expert: Path) -> None:
    s = distill(_spec(tmp_path, expert, "iterations=6"), quiet=True)
    run = s.run_dir
    assert (s.first_iteration, s.last_iteration) == (0, 6) and has_training_state(run)
    rows = _rows(run)
    la = [float(r["loss_action"]) for r in rows]
    assert len(la) == 6 and all(map(torch.isfinite, torch.tensor(la)))
    assert sum(la[-2:]) / 2 < 0.7 * la[0], la
    # the lambda_m anneal starts at 0 and rises; every active stage logs a perplexity in [1, K]
    lam = [float(r["lambda_m"]) for r in rows]
    assert lam[0] == 0.0 and lam == sorted(lam) and lam[-1] > 0
    ppl = [float(rows[-1][f"perplexity_{i}"]) for i in range(1, 9)]
    assert any(1.0 <= p <= 1024 for p in ppl)
    # the inference checkpoint and the expert copy (same bytes as the source)
    hmp = HMP.from_pretrained(run / HMP_DIR)
    assert hmp.spec.rvq.estimator == "rotation" and bool(hmp.rvq.initialised.all())
    assert checkpoint_hashes(run / EXPERT_DIR) == checkpoint_hashes(expert)
    summary = json.loads((run / SUMMARY_FILE).read_text())
    assert summary["iterations"] == [1, 6] and summary["loss_action"] == pytest.approx(sum(la) / 6)
    before = {k: v.clone() for k, v in hmp.state_dict().items()}

    with pytest.raises(UserError, match="already holds a training state"):
        distill(_spec(tmp_path, expert, "iterations=8"), quiet=True)
    s2 = distill(_spec(tmp_path, expert, "iterations=8"), resume=True, quiet=True)
    assert (s2.first_iteration, s2.last_iteration, s2.warmup_steps) == (6, 8, 5)  # 0.1 s of expert warm-up
    rows = _rows(run)
    assert [int(r["iteration"]) for r in rows] == list(range(1, 9))
    # continued from the saved student: the loss does not jump back to its initial level
    assert float(rows[6]["loss_action"]) < 0.7 * la[0], [r["loss_action"] for r in rows]
    assert json.loads((run / META_FILE).read_text())["iteration"] == 8
    after = HMP.from_pretrained(run / HMP_DIR).state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in before)  # it trained on


def test_max_minutes_stops_with_a_save(tmp_path: Path, expert: Path) -> None:
    s = distill(_spec(tmp_path, expert, "iterations=20", "save_interval=10"), max_minutes=0.2 / 60, quiet=True)
    assert 1 <= s.last_iteration < 20
    assert json.loads((s.run_dir / META_FILE).read_text())["iteration"] == s.last_iteration
    assert len(_rows(s.run_dir)) == s.last_iteration


def test_resume_refuses_another_expert(tmp_path: Path, expert: Path) -> None:
    distill(_spec(tmp_path, expert, "iterations=1"), quiet=True)
    other = tmp_path / "other_expert"
    from hmpzoo.models.expert import ExpertPolicy

    e = ExpertPolicy.from_pretrained(expert)
    with torch.no_grad():
        e.mlp[0].weight.add_(0.01)
    e.save_pretrained(other)
    with pytest.raises(UserError, match="another expert"):
        distill(_spec(tmp_path, other, "iterations=2"), resume=True, quiet=True)


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        out |= _flat(v, f"{prefix}{k}.") if isinstance(v, dict) else {f"{prefix}{k}": v}
    return out


def test_rt_and_ste_specs_differ_only_in_the_estimator() -> None:
    rt, ste = load_any(ROOT / "specs/train/hmp_rt.yaml"), load_any(ROOT / "specs/train/hmp_ste.yaml")
    assert isinstance(rt, DistillSpec) and isinstance(ste, DistillSpec)
    a, b = _flat(rt.model_dump(mode="json")), _flat(ste.model_dump(mode="json"))
    assert a.keys() == b.keys()
    assert {k for k in a if a[k] != b[k]} == {"name", "hmp.rvq.estimator"}
    assert (rt.hmp.rvq.estimator, ste.hmp.rvq.estimator) == ("rotation", "ste")
    # the paper's settings (Sec. IV-A)
    r = rt.hmp.rvq
    assert (r.stages, r.codes, r.dim, r.decay, r.beta, r.dropout) == (8, 1024, 128, 0.99, 1.0, True)
    loss = rt.loss
    assert (loss.action, loss.magnitude, loss.temporal, loss.commit) == (10.0, 1.0, 0.05, 1.0)
    assert rt.iterations == 6000


def test_cli_train_runs_a_distill_spec(tmp_path: Path, expert: Path, capsys) -> None:
    from hmpzoo.cli.app import app
    from hmpzoo.cli.errors import run_guarded

    argv = ["train", str(ROOT / "specs/train/hmp_smoke_cpu.yaml"), "--set", f"out_dir={tmp_path}",
            "--set", f"expert={expert}", "--set", "sim.threads=1", "--set", f"task.motions={MOTIONS}",
            "--iterations", "1", "--quiet"]  # fmt: skip
    assert run_guarded(app, argv) == 0, capsys.readouterr().err
    run = tmp_path / "hmp_smoke_cpu"
    assert len(_rows(run)) == 1 and (run / HMP_DIR / "model.safetensors").is_file()
    assert (run / "train_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the distillation curves
    assert "iterations 0 -> 1" in capsys.readouterr().err
    # a missing expert is one line for the user, not a traceback
    argv[5] = f"expert={tmp_path / 'nope'}"
    assert run_guarded(app, [*argv, "--resume"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1 and "nope" in err, err


def test_evaluation_during_distillation_scores_the_saved_hmp(tmp_path: Path, expert: Path, capsys) -> None:
    """`evaluation:` in a distill spec scores run_dir/hmp (reference encoder + decoder, the expert beside it)."""
    from hmpzoo.cli.app import app
    from hmpzoo.cli.errors import run_guarded
    from hmpzoo.eval.protocol import load_protocol
    from hmpzoo.eval.results import read_result
    from hmpzoo.eval.runner import run_protocol

    proto = tmp_path / "fidelity_tiny.yaml"
    proto.write_text(f"extends: {ROOT / 'specs/protocols/tracking_fidelity.yaml'}\nname: fidelity_tiny\n"
                     "num_envs: 4\nduration_s: 1.0\nbootstrap: {n_resamples: 200}\n"
                     "tracking_fidelity: {motion_set: motions/synthetic_tiny.yaml}\n")  # fmt: skip
    argv = ["train", str(ROOT / "specs/train/hmp_smoke_cpu.yaml"), "--set", f"out_dir={tmp_path}",
            "--set", f"expert={expert}", "--set", "sim.threads=1", "--set", f"task.motions={MOTIONS}",
            "--set", f"evaluation={{protocol: {proto}, interval: 1}}", "--iterations", "2", "--quiet"]  # fmt: skip
    assert run_guarded(app, argv) == 0, capsys.readouterr().err
    err = " ".join(capsys.readouterr().err.split())  # rich may wrap the console line
    assert "(last: iteration 2, fidelity_tiny: body_pos_error " in err
    run = tmp_path / "hmp_smoke_cpu"
    with open(run / "eval_log.csv", newline="") as f:
        assert [r["iteration"] for r in csv.DictReader(f)] == ["1", "2"]
    assert (run / "eval_curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    first, result = (read_result(run / f"evals/fidelity_tiny/it00000{i}/result.json") for i in (1, 2))
    sha = checkpoint_hashes(run / HMP_DIR)["model.safetensors"]
    assert result.provenance.checkpoints == {"hmp/model.safetensors": sha}
    assert first.provenance.checkpoints["hmp/model.safetensors"] != sha  # saved at iteration 1 for its evaluation
    spec = _spec(tmp_path, expert)
    again = run_protocol(load_protocol(proto), str(run / HMP_DIR), spec)
    assert [a.value for a in again.aggregates] == [a.value for a in result.aggregates]
