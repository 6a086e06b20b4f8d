"""A CPU smoke run of the expert's PPO training on the synthetic set: reward rises, resume continues."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from hmpzoo.specs.loader import load_spec
from hmpzoo.tasks.tracking import TASK_VERSION
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.ppo import LOG_FILE, _stateful, build, train
from hmpzoo.train.state import META_FILE, STATE_FILE, has_training_state, load_training_state

ROOT = Path(__file__).resolve().parents[2]


def _spec(tmp_path: Path, iterations: int) -> TrainSpec:
    return load_spec(TrainSpec, ROOT / "specs/train/expert_smoke_cpu.yaml",
                     [f"out_dir={tmp_path}", f"iterations={iterations}", "sim.num_envs=32", "sim.threads=1",
                      "resume_warmup_s=0.2", f"task.motions={ROOT / 'specs/motions/synthetic_tiny.yaml'}"])  # fmt: skip


def _rows(run: Path) -> list[dict]:
    with open(run / LOG_FILE, newline="") as f:
        return list(csv.DictReader(f))


def test_reward_rises_and_resume_continues(tmp_path: Path) -> None:
    s = train(_spec(tmp_path, 8), quiet=True)
    assert (s.first_iteration, s.last_iteration) == (0, 8) and has_training_state(s.run_dir)
    rewards = [float(r["reward"]) for r in _rows(s.run_dir)]
    assert len(rewards) == 8 and all(map(torch.isfinite, torch.tensor(rewards)))
    assert sum(rewards[-3:]) / 3 > sum(rewards[:2]) / 2, rewards
    last = _rows(s.run_dir)[-1]  # where the adaptive sampler sends the starts (3 clips of equal length: base 1/3)
    assert 0.0 < float(last["sampling_entropy"]) <= 1.0
    assert float(last["sampling_top_clip_share"]) >= float(last["sampling_top_clip_base_share"]) > 0.0

    # the adaptive sampler's EMAs (failures, env-steps per bin) are part of the state; a resumed env starts from them
    state = load_file(str(s.run_dir / STATE_FILE))
    fails, visits = state["env.task.bin_failure_ema"], state["env.task.bin_visit_ema"]
    assert fails.sum() > 0 and visits.sum() > 0
    env, alg, _ = build(_spec(tmp_path, 10))
    load_training_state(s.run_dir, _stateful(alg, env), alg.optimizer)
    assert torch.equal(env.task.lib.sampler.fail_ema, fails) and torch.equal(env.task.lib.sampler.visit_ema, visits)
    env.sim.close()

    s2 = train(_spec(tmp_path, 10), resume=True, quiet=True)
    assert (s2.first_iteration, s2.last_iteration) == (8, 10) and s2.warmup_steps == 10  # 0.2 s at 50 Hz
    assert s.warmup_steps == 0  # a fresh run has nothing to warm up
    assert [int(r["iteration"]) for r in _rows(s.run_dir)] == list(range(1, 11))


def test_refuses_to_overwrite_a_run_or_resume_another_task_version(tmp_path: Path) -> None:
    from hmpzoo.cli.errors import UserError

    s = train(_spec(tmp_path, 1), quiet=True)
    with pytest.raises(UserError, match="already holds a training state"):
        train(_spec(tmp_path, 2), quiet=True)
    meta_file = s.run_dir / META_FILE
    meta = json.loads(meta_file.read_text())
    assert meta["task_version"] == TASK_VERSION
    assert len(meta["git_commit"]) == 40 and "torch" in meta["versions"]  # what trained it
    meta_file.write_text(json.dumps({**meta, "task_version": TASK_VERSION - 1}))
    with pytest.raises(UserError, match=f"version {TASK_VERSION - 1} of the tracking task.*start a new run"):
        train(_spec(tmp_path, 2), resume=True, quiet=True)


def test_resume_from_a_state_without_the_env_part_reports_it(tmp_path: Path) -> None:
    """A state written before the env's part was saved (the v1 expert run) resumes, and says what started fresh."""
    from safetensors.torch import save_file

    s = train(_spec(tmp_path, 1), quiet=True)
    path = s.run_dir / STATE_FILE
    save_file({k: v for k, v in load_file(str(path)).items() if not k.startswith("env.")}, str(path))
    s2 = train(_spec(tmp_path, 2), resume=True, quiet=True)
    assert s2.not_restored == ("env",) and (s2.first_iteration, s2.last_iteration) == (1, 2)
    assert "env.task.bin_failure_ema" in load_file(str(path))  # saved again by the resumed run


def test_warm_up_steps_the_envs_and_stores_nothing(tmp_path: Path) -> None:
    from hmpzoo.train.ppo import warm_up

    spec = _spec(tmp_path, 1)
    env, alg, _ = build(spec.model_copy(update={"task": spec.task.model_copy(update={"episode_length_s": 0.2})}))
    before = env.sim.qpos.clone()
    assert warm_up(env, lambda o: alg.actor(o, stochastic_output=True), 0.1) == 5  # 0.1 s at 50 Hz
    assert alg.storage.step == 0  # nothing stored for learning
    assert not torch.equal(env.sim.qpos, before) and (env.episode_length_buf > 0).any()
    assert warm_up(env, lambda o: alg.actor(o, stochastic_output=True), None) == 10  # one 0.2 s episode
    env.sim.close()


def _tiny_fidelity(tmp_path: Path) -> Path:
    p = tmp_path / "fidelity_tiny.yaml"
    p.write_text(f"extends: {ROOT / 'specs/protocols/tracking_fidelity.yaml'}\nname: fidelity_tiny\nnum_envs: 4\n"
                 "duration_s: 1.0\nbootstrap: {n_resamples: 200}\ntracking_fidelity:\n"
                 "  motion_set: motions/synthetic_tiny.yaml\n")  # fmt: skip
    return p


def test_evaluation_during_training_scores_each_saved_policy(tmp_path: Path) -> None:
    """`evaluation:` scores the policy saved at every `interval` iterations, as `hmpzoo eval` scores that folder."""
    from hmpzoo.eval.protocol import load_protocol
    from hmpzoo.eval.results import read_result
    from hmpzoo.eval.runner import run_protocol
    from hmpzoo.train.curves import plot_eval_log
    from hmpzoo.train.evaluation import EVAL_LOG, EVALS_DIR
    from hmpzoo.zoo.refs import checkpoint_hashes

    proto = _tiny_fidelity(tmp_path)
    spec = _spec(tmp_path, 4).model_copy(update={"save_interval": 3})  # evaluations at 2 and 4 save there too
    spec = spec.model_validate({**spec.model_dump(), "evaluation": {"protocol": str(proto), "interval": 2}})
    s = train(spec, quiet=True)
    with open(s.run_dir / EVAL_LOG, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [2, 4] and {r["protocol"] for r in rows} == {"fidelity_tiny"}
    for r in rows:
        assert float(r["body_pos_error_ci_low"]) <= float(r["body_pos_error"]) <= float(r["body_pos_error_ci_high"])
    results = [read_result(s.run_dir / EVALS_DIR / "fidelity_tiny" / f"it{i:06d}" / "result.json") for i in (2, 4)]
    shas = [r.provenance.checkpoints["policy/model.safetensors"] for r in results]
    assert shas[1] == checkpoint_hashes(s.run_dir / "policy")["model.safetensors"] != shas[0]  # each its own policy
    # the last evaluation is what `hmpzoo eval` gives for the run's final policy folder
    again = run_protocol(load_protocol(proto), str(s.run_dir / "policy"), spec)
    assert [a.value for a in again.aggregates] == [a.value for a in results[1].aggregates]
    assert float(rows[1]["body_pos_error"]) == pytest.approx(results[1].aggregates[0].value, rel=1e-5)
    png = plot_eval_log(s.run_dir / EVAL_LOG, tmp_path / "eval_curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # a chunk cut off while it scored iteration 4 (saved, not logged): the next chunk scores it before training on
    log = (s.run_dir / EVAL_LOG).read_text().splitlines()
    (s.run_dir / EVAL_LOG).write_text("\n".join(log[:-1]) + "\n")
    s2 = train(spec.model_copy(update={"iterations": 5}), resume=True, quiet=True)
    assert (s2.first_iteration, s2.last_iteration) == (4, 5)
    with open(s.run_dir / EVAL_LOG, newline="") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [2, 4]
    redone = read_result(s.run_dir / EVALS_DIR / "fidelity_tiny" / "it000004" / "result.json")
    assert [a.value for a in redone.aggregates] == [a.value for a in results[1].aggregates]


def test_an_evaluation_that_cannot_run_stops_the_run_before_it_starts(tmp_path: Path) -> None:
    """An unknown protocol, or one whose command the policy does not follow (velocity commands for the expert)."""
    from hmpzoo.cli.errors import UserError
    from hmpzoo.specs.loader import SpecError

    spec = _spec(tmp_path, 2)
    for protocol, error, match in (("no_such_protocol", SpecError, "unknown protocol 'no_such_protocol'"),
                                   ("velocity_tracking_cpu64", UserError, "cannot score what this run trains "
                                    r"\(expert\); choose one of task tracking_fidelity")):  # fmt: skip
        bad = spec.model_validate({**spec.model_dump(), "evaluation": {"protocol": protocol, "interval": 1}})
        with pytest.raises(error, match=match):
            train(bad, quiet=True)
        assert not (tmp_path / spec.name).exists()


def test_motion_sampling_reports_where_the_starts_go(tmp_path: Path, capsys) -> None:
    """`hmpzoo motion sampling RUN --json`: every bin's failure rate and share of starts, from the saved state."""
    from hmpzoo.cli.app import app
    from hmpzoo.cli.errors import run_guarded

    s = train(_spec(tmp_path, 3), quiet=True)
    capsys.readouterr()
    assert run_guarded(app, ["motion", "sampling", str(s.run_dir), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    state = load_file(str(s.run_dir / STATE_FILE))
    fails, visits = state["env.task.bin_failure_ema"].double(), state["env.task.bin_visit_ema"].double()
    assert len(out["bins"]) == len(fails) and len(out["clips"]) == 3  # the synthetic set's three clips
    for key in ("start_share", "base_share"):
        assert sum(r[key] for r in out["bins"]) == pytest.approx(1.0, abs=1e-5)
        assert sum(r[key] for r in out["clips"]) == pytest.approx(1.0, abs=1e-5)
    b = int(visits.argmax())
    assert out["bins"][b]["failures_per_1000_steps"] == pytest.approx(1e3 * float(fails[b] / visits[b]), rel=1e-5)
    assert run_guarded(app, ["motion", "sampling", str(s.run_dir)]) == 0  # the tables
    assert "bins that draw the most starts" in capsys.readouterr().out
    assert run_guarded(app, ["motion", "sampling", str(tmp_path)]) == 2  # not a run folder: one line
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "not a training run folder" in err and err.count("\n") == 1
