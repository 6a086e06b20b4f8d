"""LocomotionEnv on the real simulator: episode resets never touch the caller's action tensor."""

from __future__ import annotations

import pytest
import torch

from hmpzoo.assets.config import RobotSpec
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.sim import make_sim
from hmpzoo.sim.config import SimSpec
from hmpzoo.tasks.config import VelocityTaskSpec
from hmpzoo.tasks.velocity import VelocityTask


def test_reset_leaves_the_policys_actions_intact() -> None:
    """PPO stores the very tensor it passed to step(); an in-place reset of it would corrupt the rollout."""
    sim = make_sim(RobotSpec(), SimSpec(num_envs=3, threads=1))
    task = VelocityTask(VelocityTaskSpec(episode_length_s=0.02, curriculum_iterations=0))  # every step ends
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False))
    actions = torch.randn(3, 29, generator=torch.Generator().manual_seed(0))
    before = actions.clone()
    _, _, dones, _ = env.step(actions)
    assert dones.all()
    assert torch.equal(actions, before)
    assert (env.joint_action == 0).all()  # the env's own copy was reset for the new episodes
    sim.close()


def test_desynchronized_timeouts_move_only_the_first_time_limit() -> None:
    """Each env's first episode ends `offset` steps early; episodes after a reset run the full length."""
    n, steps = 6, 5  # episodes of 5 control steps
    sim = make_sim(RobotSpec(), SimSpec(num_envs=n, threads=1))
    task = VelocityTask(VelocityTaskSpec(episode_length_s=steps * 0.02, curriculum_iterations=0))
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=3)
    env.desynchronize_timeouts()
    offset = env._timeout_offset.clone()
    assert offset.unique().numel() > 1 and (offset >= 0).all() and (offset < steps).all()
    ends: list[list[int]] = [[] for _ in range(n)]
    for t in range(1, 2 * steps + 1):
        _, _, dones, extras = env.step(torch.zeros(n, 29))
        assert (extras["time_outs"] == dones).all()  # standing still for 0.1 s: no falls
        for i in dones.nonzero().squeeze(-1).tolist():
            ends[i].append(t)
    for i in range(n):
        first = steps - int(offset[i])
        assert ends[i][:2] == [first, first + steps], (i, ends[i])
    sim.close()


def test_episode_log_is_each_terms_mean_per_second_over_the_ended_episodes() -> None:
    n, steps = 4, 5
    sim = make_sim(RobotSpec(), SimSpec(num_envs=n, threads=1))
    task = VelocityTask(VelocityTaskSpec(episode_length_s=steps * 0.02, curriculum_iterations=0))
    env = LocomotionEnv(sim, task, RandomizationSpec(enabled=False), NoiseSpec(enabled=False), seed=5)
    seen: list[dict[str, torch.Tensor]] = []
    rewards = task.rewards
    task.rewards = lambda: seen.append(rewards()) or seen[-1]
    for _ in range(steps):
        _, reward, dones, extras = env.step(torch.zeros(n, 29))
        torch.testing.assert_close(reward, torch.stack(list(seen[-1].values())).sum(0))
    assert dones.all()  # every env ended its first episode on this step
    log = extras["log"]
    assert log["Episode/length_s"] == pytest.approx(steps * 0.02)
    for name in seen[0]:
        expected = sum(s[name] for s in seen) / (steps * 0.02)  # (N,) per second of episode
        assert float(log[f"Episode_Reward/{name}"]) == pytest.approx(float(expected.mean()), rel=1e-5, abs=1e-7)
    _, _, _, extras = env.step(torch.zeros(n, 29))
    assert extras["log"] == {}  # no episode ended: sums restarted with the new episodes
    sim.close()
