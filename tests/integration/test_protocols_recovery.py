"""recovery end to end on the mujoco backend with a built-in policy (tiny size); lying starts in the physics."""

from __future__ import annotations

import math
from pathlib import Path

import torch

from hmpzoo.assets.config import RobotSpec
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.runner import run_protocol, write_outputs
from hmpzoo.sim import make_sim
from hmpzoo.sim.config import SimSpec
from hmpzoo.tasks.config import RecoveryTaskSpec
from hmpzoo.tasks.recovery import RecoveryTask


def test_recovery_end_to_end(tmp_path: Path) -> None:
    # kicks at 0.5, 1.5, 2.5 s; a PD-damping policy falls once and stays down; 0.5 s window: falls are counted
    p = load_protocol("recovery", ["num_envs=4", "duration_s=3", "recovery.first_kick_s=0.5",
                                   "recovery.kick_interval_s=1.0", "recovery.recovery_window_s=0.5",
                                   "bootstrap.n_resamples=200"])  # fmt: skip
    result = run_protocol(p, "builtin:hold_current")
    episodes, falls = result.tables["episodes"].rows, result.tables["falls"].rows
    assert all(r["kicks"] == 3 for r in episodes)
    assert len(falls) == sum(r["falls"] for r in episodes) >= 4
    assert all(r["fell"] and r["fallen_s"] > 0.5 and not r["sim_reset"] for r in episodes)  # not terminal
    assert all(not f["recovered"] and f["t_upright_s"] is None and 0 < f["t_fall_s"] < 3.0 for f in falls)
    assert result.aggregate("recovered_share").value == 0.0
    assert result.aggregate("time_back_upright").n == 0  # no recovery, no time
    assert result.aggregate("falls_per_rollout").value >= 1.0 and result.aggregate("fall_rate").value == 100.0
    write_outputs(result, tmp_path / "rec", report=True, duration_s=p.duration_s)
    assert (tmp_path / "rec" / "recovery_timeline.png").is_file()


def test_recovery_falls_are_censored_by_a_long_window() -> None:
    p = load_protocol("recovery", ["num_envs=2", "duration_s=2", "bootstrap.n_resamples=200"])  # first kick at 5 s
    result = run_protocol(p, "builtin:zero_action")
    assert all(r["kicks"] == 0 and r["falls_counted"] == 0 for r in result.tables["episodes"].rows)
    assert all(f["censored"] for f in result.tables["falls"].rows)
    assert result.aggregate("recovered_share").value is None  # 5 s windows do not fit in 2 s


def test_lying_starts_settle_on_the_floor() -> None:
    sim = make_sim(RobotSpec(), SimSpec(num_envs=2, threads=1))
    try:
        task = RecoveryTask(RecoveryTaskSpec(fallen_start_share=1.0, kicks=[], first_kick_s=(9.0, 9.0)))
        env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=3)
        assert task.started_fallen.all()
        for _ in range(25):
            _, reward, dones, _ = env.step(torch.zeros(2, 29))
            assert torch.isfinite(reward).all() and not dones.any()
        assert (sim.qpos[:, 2] < 0.4).all() and task.last_fallen.all() and not sim.nan_reset.any()
        assert (sim.qvel[:, :3].norm(dim=-1) < 1.0).all()  # it lies still instead of being launched off the floor
        assert math.isfinite(float(sim.qpos.abs().max()))
    finally:
        sim.close()
