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
