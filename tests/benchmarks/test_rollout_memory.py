"""Rollout memory of a PPO iteration with the multi-categorical actor, per ``stored_params`` mode, on CPU.

Measured: (1) the bytes rsl-rl's ``RolloutStorage`` keeps for ``distribution_params`` (resident all training long);
(2) the transient peak of one steady-state PPO iteration (T rollout steps, returns, update) above the level before it,
from the torch profiler's CPU allocation events. Both are measured at N = 16, 32, 64 envs with the paper's T = 24,
M = 8, K = 1024, 4 mini-batches, and extrapolated linearly in N to N = 4096:

    storage(N)   = T * N * b,    b = 4 M K (logits_fp32), 4 ceil(M K / 2) (log_softmax_fp16), 4 (log_prob)
    transient(N) = a0 + a1 * N   (least squares over the three sizes; constant part: model, grads, Adam state)

One learning epoch is run: further epochs repeat the same mini-batch transients and do not raise the peak. The actor
here has one hidden layer of 64; the paper's wider MLP changes the constant part, not the per-env slope much.
Run ``pytest tests/benchmarks/test_rollout_memory.py -s`` to print the table.
"""

from __future__ import annotations

import io
from contextlib import redirect_stdout

import pytest
import torch
from rsl_rl.algorithms import PPO
from rsl_rl.env import VecEnv
from tensordict import TensorDict
from torch.profiler import ProfilerActivity, profile

from hmpzoo.models.distributions import MultiCategoricalDistribution

T, M, K, FULL_ENVS = 24, 8, 1024, 4096
SIZES = (16, 32, 64)
MODES = ("logits_fp32", "log_softmax_fp16", "log_prob")


class RandomRewardEnv(VecEnv):
    """Observations (N, 16) Gaussian, reward (N,) = fraction of stage-0 codes below K/2; never done."""

    def __init__(self, num_envs: int) -> None:
        self.num_envs, self.num_actions, self.device, self.cfg, self.max_episode_length = num_envs, M, "cpu", {}, 1000
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)

    def get_observations(self) -> TensorDict:
        return TensorDict({"policy": torch.randn(self.num_envs, 16)}, batch_size=[self.num_envs])

    def step(self, actions: torch.Tensor) -> tuple[TensorDict, torch.Tensor, torch.Tensor, dict]:
        return self.get_observations(), (actions[:, 0] < K / 2).float(), torch.zeros(self.num_envs), {}


def _ppo(num_envs: int, stored_params: str) -> tuple[PPO, RandomRewardEnv]:
    env = RandomRewardEnv(num_envs)
    cfg = {
        "algorithm": {"class_name": "PPO", "num_learning_epochs": 1, "num_mini_batches": 4},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": [64],
            "distribution_cfg": {
                "class_name": "hmpzoo.models.distributions:MultiCategoricalDistribution",
                "num_codes": K,
                "stored_params": stored_params,
            },
        },
        "critic": {"class_name": "MLPModel", "hidden_dims": [64]},
        "obs_groups": {"actor": ["policy"], "critic": ["policy"]},
        "num_steps_per_env": T,
        "multi_gpu": None,
    }
    with redirect_stdout(io.StringIO()):  # construct_algorithm prints the models
        alg = PPO.construct_algorithm(env.get_observations(), env, cfg, device="cpu")
    return alg, env


def _iteration(alg: PPO, env: RandomRewardEnv) -> None:
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(T):
            actions = alg.act(obs)
            obs, rewards, dones, extras = env.step(actions)
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)
    alg.update()


def _transient_peak_bytes(fn) -> int:
    """Peak of torch's CPU allocations during ``fn()`` above the level at its start (profiler memory events)."""
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    events = sorted(
        (e.start_ns(), e.nbytes())
        for e in prof.profiler.kineto_results.events()
        if e.name() == "[memory]" and e.device_type() == torch.autograd.DeviceType.CPU
    )
    level = peak = 0
    for _, nbytes in events:
        level += nbytes
        peak = max(peak, level)
    return peak


def _measure(stored_params: str) -> dict[str, float]:
    storage, transient = [], []
    for n in SIZES:
        torch.manual_seed(0)
        alg, env = _ppo(n, stored_params)
        _iteration(alg, env)  # warm-up: allocates the storage's params, Adam state, grads
        storage.append(sum(p.nbytes for p in alg.storage.distribution_params))
        transient.append(_transient_peak_bytes(lambda alg=alg, env=env: _iteration(alg, env)))
    x = torch.tensor(SIZES, dtype=torch.float64)
    y = torch.tensor(transient, dtype=torch.float64)
    slope = ((x - x.mean()) * (y - y.mean())).sum() / ((x - x.mean()) ** 2).sum()
    intercept = y.mean() - slope * x.mean()
    residual = (y - (intercept + slope * x)).abs().max() / y.max()
    storage_per_env = storage[-1] / SIZES[-1]
    return {
        "storage_bytes": storage,
        "transient_bytes": transient,
        "fit_residual": residual.item(),
        "full_storage_bytes": storage_per_env * FULL_ENVS,
        "full_transient_bytes": (intercept + slope * FULL_ENVS).item(),
    }


@pytest.fixture(scope="module")
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


_RESULTS: dict[str, dict[str, float]] = {}


@pytest.mark.parametrize("mode", MODES)
def test_rollout_memory(mode: str, benchmark, one_thread) -> None:
    result = benchmark.pedantic(_measure, args=(mode,), rounds=1, iterations=1)
    benchmark.extra_info.update(result)
    _RESULTS[mode] = result

    bytes_per_env_step = MultiCategoricalDistribution(M, K, stored_params=mode).stored_bytes_per_step(1)
    expected = {"logits_fp32": 4 * M * K, "log_softmax_fp16": 2 * M * K, "log_prob": 4}[mode]
    assert bytes_per_env_step == expected
    assert result["storage_bytes"] == [T * n * expected for n in SIZES]
    assert result["full_storage_bytes"] == T * FULL_ENVS * expected
    assert result["fit_residual"] < 0.1, result  # the transient really is linear in N: the extrapolation holds
    total = result["full_storage_bytes"] + result["full_transient_bytes"]
    print(
        f"\n{mode:>17}: storage {result['full_storage_bytes'] / 1e9:.3f} GB + transient "
        f"{result['full_transient_bytes'] / 1e9:.3f} GB = {total / 1e9:.3f} GB at N={FULL_ENVS}, T={T} "
        f"(measured transient {[round(b / 1e6, 1) for b in result['transient_bytes']]} MB at N={list(SIZES)})"
    )


def test_log_prob_mode_has_the_lowest_peak(one_thread) -> None:
    """Runs after the parametrized test (file order); measures what it lacks."""
    for mode in MODES:
        if mode not in _RESULTS:
            _RESULTS[mode] = _measure(mode)
    totals = {m: r["full_storage_bytes"] + r["full_transient_bytes"] for m, r in _RESULTS.items()}
    assert totals["log_prob"] < totals["log_softmax_fp16"] < totals["logits_fp32"], totals
    # storing only log-probs saves at least the fp32 logits buffer (3.2 GB) minus 1 MB
    assert totals["logits_fp32"] - totals["log_prob"] > 4 * T * FULL_ENVS * M * K - 1e6, totals
