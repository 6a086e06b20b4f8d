"""Phase-2 protocols end to end at tiny size: codebook (HMP + its expert) and distillation fidelity
(tracking_fidelity on the expert and on reference encoder + HMP), both through `hmpzoo eval`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmpzoo.cli.app import _default_subcommand, app
from hmpzoo.cli.errors import UserError, run_guarded
from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.results import read_result
from hmpzoo.eval.runner import run_protocol
from hmpzoo.sim.config import SimSpec
from hmpzoo.specs.loader import load_spec
from hmpzoo.specs.run import RunSpec
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.distill import distill
from hmpzoo.train.distill_config import DistillSpec
from hmpzoo.train.ppo import train

ROOT = Path(__file__).resolve().parents[2]
MOTIONS = ROOT / "specs/motions/synthetic_tiny.yaml"
TINY = ["num_envs=4", "duration_s=1.0", "bootstrap.n_resamples=200"]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    """A distillation run folder (hmp/ + expert/) from a 1-iteration expert and 2 distillation iterations."""
    out = tmp_path_factory.mktemp("runs")
    ex = load_spec(TrainSpec, ROOT / "specs/train/expert_smoke_cpu.yaml",
                   [f"out_dir={out}", "iterations=1", "sim.num_envs=16", "sim.threads=1",
                      f"task.motions={MOTIONS}"])  # fmt: skip
    expert = train(ex, quiet=True).run_dir / "policy"
    spec = load_spec(DistillSpec, ROOT / "specs/train/hmp_smoke_cpu.yaml",
                     [f"out_dir={out}", f"expert={expert}", "iterations=2", "sim.threads=1",
                      f"task.motions={MOTIONS}"])  # fmt: skip
    return distill(spec, quiet=True).run_dir


def _protocol_file(tmp_path: Path, base: str, section: str) -> Path:
    p = tmp_path / f"{base}_tiny.yaml"
    p.write_text(f"extends: {ROOT / 'specs/protocols' / base}.yaml\nname: {base}_tiny\nnum_envs: 4\n"
                 f"duration_s: 1.0\nbootstrap: {{n_resamples: 200}}\n{section}:\n"
                 "  motion_set: motions/synthetic_tiny.yaml\n")  # fmt: skip
    return p


def _eval(tmp_path: Path, protocol: Path, policies: list[Path], capsys) -> Path:
    spec = tmp_path / f"eval_{protocol.stem}.yaml"
    spec.write_text(f"kind: eval\nname: e\nsim: {{threads: 1}}\nprotocols: [{protocol}]\n"
                    f"policies: [{', '.join(map(str, policies))}]\nout_dir: {tmp_path}\nreport: false\n")  # fmt: skip
    assert run_guarded(app, _default_subcommand(["eval", str(spec)])) == 0, capsys.readouterr().err
    return tmp_path / "e" / protocol.stem


def test_codebook_protocol_end_to_end(tmp_path: Path, run_dir: Path, capsys) -> None:
    folder = _eval(tmp_path, _protocol_file(tmp_path, "codebook", "codebook"), [run_dir / "hmp"], capsys)
    (res,) = [read_result(p) for p in folder.glob("*/result.json")]
    aggs = {a.name: a for a in res.aggregates}
    for name in ("yhat_norm", "y_norm", "quant_error", "coarse_residual", "fine_refinement", "action_mse",
                 "perplexity", "loss_magnitude", "loss_temporal", "loss_commit", "code_usage",
                 "fall_rate_hmp", "fall_rate_no_residual", "fall_rate_no_prop",
                 *(f"perplexity@{i}" for i in range(1, 9))):  # fmt: skip
        assert aggs[name].value is not None and math.isfinite(aggs[name].value), name
    assert 1.0 <= aggs["perplexity"].value <= 1024 and 0.0 < aggs["code_usage"].value <= 1.0
    ep, st, ab = res.tables["episodes"], res.tables["stages"], res.tables["ablations"]
    assert len(ep.rows) == 4 and len(st.rows) == 8 and len(ab.rows) == 3 * 4
    assert sorted({r["ablation"] for r in ab.rows}) == ["no_prop", "no_residual", "none"]
    # every rollout has the same number of steps, so the mean of the per-rollout means equals the pooled
    # per-stage mean residual: after all 8 stages it is |y - y_hat|, after stage 3 the coarse residual
    res_norm = st.array("residual_norm")
    assert res_norm[7] == pytest.approx(ep.array("quant_error").mean(), rel=1e-4)
    assert res_norm[2] == pytest.approx(ep.array("coarse_residual").mean(), rel=1e-4)
    assert np.all(ep.array("loss_magnitude") > 0) and np.all(ep.array("action_mse") > 0)
    assert set(res.provenance.checkpoints) == {"hmp/model.safetensors", "expert/model.safetensors"}


def test_codebook_refuses_a_policy_that_is_not_an_hmp(run_dir: Path) -> None:
    p = load_protocol("codebook", [*TINY, "codebook.motion_set=motions/synthetic_tiny.yaml"])
    with pytest.raises(UserError, match="not an HMP"):
        run_protocol(p, str(run_dir / "expert"), RunSpec(sim=SimSpec(threads=1)))
    with pytest.raises(UserError, match="M = 8, K = 1024"):
        run_protocol(load_protocol("codebook", [*TINY, "codebook.num_codes=64"]), str(run_dir / "hmp"),
                     RunSpec(sim=SimSpec(threads=1)))  # fmt: skip


def test_distillation_fidelity_expert_vs_hmp_through_eval(tmp_path: Path, run_dir: Path, capsys) -> None:
    proto = _protocol_file(tmp_path, "tracking_fidelity", "tracking_fidelity")
    folder = _eval(tmp_path, proto, [run_dir / "expert", run_dir / "hmp"], capsys)
    results = {p.parent.name: read_result(p) for p in folder.glob("*/result.json")}
    assert len(results) == 2
    by_kind = {("hmp" if k.endswith("hmp") else "expert"): r for k, r in results.items()}
    assert set(by_kind["hmp"].provenance.checkpoints) == {"hmp/model.safetensors"}
    for r in by_kind.values():
        for name in ("body_pos_error", "body_orient_error", "joint_pos_error", "action_norm"):
            v = r.aggregate(name).value
            assert v is not None and math.isfinite(v) and v > 0, name
    # the two policies act differently: their actions are not identical
    a = by_kind["expert"].tables["episodes"].array("action_norm")
    b = by_kind["hmp"].tables["episodes"].array("action_norm")
    assert not np.array_equal(a, b)
    # each row names its start clip, and the clip of its first termination exactly when it terminated
    for r in by_kind.values():
        for row in r.tables["episodes"].rows:
            assert row["start_clip"].startswith("synthetic")
            assert row["terminated_clip"].startswith("synthetic") if row["terminated"] else row["terminated_clip"] == ""
