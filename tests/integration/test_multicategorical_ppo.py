"""rsl-rl's PPO with a MultiCategoricalDistribution actor learns a contextual code-matching task on CPU."""

from __future__ import annotations

import time

import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from tensordict import TensorDict

from hmpzoo.models.distributions import MASKED_INDEX


class CodeMatchEnv(VecEnv):
    """One-step episodes: observe a context c in {0..C-1} (one-hot), pick one code a stage.

    Reward: fraction of the active stages m < M_act whose code equals ``target[c, m]``; a uniform random policy earns
    1/K on average, the optimal one 1. Stages beyond M_act must carry ``MASKED_INDEX`` (counted in ``bad_masks``).
    obs ``policy``: (N, C); actions: (N, M) float code indices; rewards, dones: (N,).
    """

    def __init__(self, num_envs: int, num_stages: int, num_codes: int, active_depth: int, num_contexts: int) -> None:
        self.num_envs, self.num_actions = num_envs, num_stages
        self.num_codes, self.active_depth, self.num_contexts = num_codes, active_depth, num_contexts
        self.device, self.cfg, self.max_episode_length = "cpu", {}, 1
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        contexts, stages = torch.arange(num_contexts).unsqueeze(1), torch.arange(num_stages).unsqueeze(0)
        self.target = (3 * contexts + 5 * stages + 1) % num_codes  # (C, M)
        self.generator = torch.Generator().manual_seed(0)
        self.bad_masks = 0
        self._resample()

    def _resample(self) -> None:
        self.context = torch.randint(self.num_contexts, (self.num_envs,), generator=self.generator)

    def get_observations(self) -> TensorDict:
        one_hot = torch.nn.functional.one_hot(self.context, self.num_contexts).float()
        return TensorDict({"policy": one_hot}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        m_act = self.active_depth
        codes = actions.long()
        self.bad_masks += int((codes[:, m_act:] != MASKED_INDEX).sum())
        hits = codes[:, :m_act] == self.target[self.context, :m_act]
        rewards = hits.float().mean(dim=1)
        self._resample()
        return self.get_observations(), rewards, torch.ones(self.num_envs), {}


def _train(stored_params: str, iterations: int, seed: int = 0) -> tuple[list[float], CodeMatchEnv, PPO]:
    torch.manual_seed(seed)
    env = CodeMatchEnv(num_envs=64, num_stages=3, num_codes=8, active_depth=2, num_contexts=4)
    obs = env.get_observations()
    cfg = {
        "algorithm": {
            "class_name": "PPO",
            "learning_rate": 1e-3,
            "num_learning_epochs": 5,
            "num_mini_batches": 4,
            "entropy_coef": 0.005,
            "desired_kl": 0.01,
            "schedule": "adaptive",
        },
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [32, 32],
            "distribution_cfg": {
                "class_name": "hmpzoo.models.distributions:MultiCategoricalDistribution",
                "num_codes": 8,
                "active_depth": 2,
                "stored_params": stored_params,
            },
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [32, 32]},
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "num_steps_per_env": 8,
        "multi_gpu": None,
    }
    alg = PPO.construct_algorithm(obs, env, cfg, device="cpu")
    mean_rewards = []
    for _ in range(iterations):
        total = 0.0
        with torch.inference_mode():
            for _ in range(cfg["num_steps_per_env"]):
                actions = alg.act(obs)
                obs, rewards, dones, extras = env.step(actions)
                alg.process_env_step(obs, rewards, dones, extras)
                total += rewards.mean().item()
            alg.compute_returns(obs)
        losses = alg.update()
        assert all(torch.isfinite(torch.tensor(v)) for v in losses.values()), losses
        mean_rewards.append(total / cfg["num_steps_per_env"])
    return mean_rewards, env, alg


@pytest.fixture
def one_thread():
    """Tiny tensors: intra-op threads only add overhead, and on a loaded machine they thrash (40x slower)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.mark.parametrize("stored_params", ["log_prob", "log_softmax_fp16"])
def test_ppo_learns_code_matching(stored_params: str, one_thread) -> None:
    start = time.perf_counter()
    rewards, env, alg = _train(stored_params, iterations=40)
    elapsed = time.perf_counter() - start

    first, last = sum(rewards[:3]) / 3, sum(rewards[-3:]) / 3
    assert first < 0.3, rewards  # near the random policy's 1/8
    assert last > 0.8, rewards
    assert env.bad_masks == 0
    # the adaptive schedule saw a finite, positive KL and moved the learning rate
    assert alg.learning_rate != 1e-3
    # the deterministic (evaluation) policy picks the targets
    alg.eval_mode()
    contexts = torch.arange(4)
    with torch.inference_mode():
        obs = TensorDict({"policy": torch.eye(4)}, batch_size=[4])
        greedy = alg.get_policy()(obs)
    assert torch.equal(greedy[:, :2].long(), env.target[contexts, :2])
    assert torch.all(greedy[:, 2:] == MASKED_INDEX)
    assert elapsed < 20.0, elapsed  # about 2 s on one thread
