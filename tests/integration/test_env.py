"""LocomotionEnv on the real simulator: episode resets never touch the caller's action tensor."""

from __future__ import annotations

import torch

from hmpzoo.assets.config import RobotSpec
from hmpzoo.envs.config import NoiseSpec, RandomizationSpec
from hmpzoo.envs.env import LocomotionEnv
from hmpzoo.sim import make_sim
from hmpzoo.sim.config import SimSpec
from hmpzoo.tasks.velocity import VelocityTask, VelocityTaskSpec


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
