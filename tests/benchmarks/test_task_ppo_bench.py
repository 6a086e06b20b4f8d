"""One PPO iteration of the velocity task through the HMP (code policy) vs the joint-space baseline, same settings.

Both runs are built from the real train specs (`specs/train/velocity_rt_d8.yaml`, `velocity_joint_baseline.yaml`):
paper-sized networks, M = 8 stages x K = 1024 codes, 24 steps a rollout, 5 epochs x 4 mini-batches. One
iteration = collect 24 steps of every env (actor, env step through the frozen HMP or joint targets, critic),
returns, update. Reported: the median wall time of each (interleaved, so that load hits both alike), their
ratio, the bytes rsl-rl's rollout storage holds (exact, by tensor), and on CUDA the peak memory allocated in
an iteration. All of it also goes into the benchmark JSON's `extra_info` (`--benchmark-json FILE`): per test
the device, sizes, median iteration / collection / learning seconds, storage and peak memory; the ratio
test adds both medians and their ratio.

Size and device come from the environment, so that the lead can run the target size on the H100:

    HMPZOO_BENCH_ENVS=4096 HMPZOO_BENCH_BACKEND=warp HMPZOO_BENCH_DEVICE=cuda \\
        pytest tests/benchmarks/test_task_ppo_bench.py --benchmark-enable -s --benchmark-json $OUT/task_ppo.json

    HMPZOO_BENCH_ENVS     number of envs (default 16)
    HMPZOO_BENCH_BACKEND  mujoco | warp (default: warp on CUDA, else mujoco)
    HMPZOO_BENCH_DEVICE   cpu | cuda (default cpu)
    HMPZOO_BENCH_HMP      an HMP checkpoint reference (default: a randomly initialised paper-size HMP)
    HMPZOO_BENCH_ROUNDS   timed iterations of each policy (default 2)

Target (issue 5): under 1.5 s an iteration through the HMP on the H100 at 4,096 envs; checked only when
benchmarks are enabled at that size on CUDA. With benchmarks disabled (the default tier) each policy runs one
warm-up and the timed rounds at 16 envs on CPU, as a smoke test of the whole path.
"""

from __future__ import annotations

import os
import statistics
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from hmpzoo.models.config import HMPSpec
from hmpzoo.models.hmp import HMP
from hmpzoo.sim.bench import machine_info
from hmpzoo.specs.loader import load_spec
from hmpzoo.train.config import TrainSpec
from hmpzoo.train.ppo import build, ppo_iteration
from hmpzoo.utils.devices import device_name

ROOT = Path(__file__).resolve().parents[2]
ENVS = int(os.environ.get("HMPZOO_BENCH_ENVS", "16"))
DEVICE = os.environ.get("HMPZOO_BENCH_DEVICE", "cpu")
BACKEND = os.environ.get("HMPZOO_BENCH_BACKEND", "warp" if DEVICE.startswith("cuda") else "mujoco")
ROUNDS = int(os.environ.get("HMPZOO_BENCH_ROUNDS", "2"))
TARGET_S, TARGET_ENVS = 1.5, 4096
MIB = 1 << 20


def storage_bytes(storage) -> dict[str, int]:
    """Bytes of every tensor rsl-rl's RolloutStorage holds, by attribute (observations by group)."""
    out: dict[str, int] = {}
    for name, v in vars(storage).items():
        if isinstance(v, torch.Tensor):
            out[name] = v.numel() * v.element_size()
        elif isinstance(v, TensorDict):
            for k, t in v.items():
                out[f"{name}.{k}"] = t.numel() * t.element_size()
        elif isinstance(v, tuple) and v and all(isinstance(t, torch.Tensor) for t in v):
            out[name] = sum(t.numel() * t.element_size() for t in v)
    return out


class _Run:
    """A built env + PPO for one train spec, stepped one iteration at a time."""

    def __init__(self, spec: TrainSpec) -> None:
        torch.manual_seed(spec.seed)
        self.env, self.alg, self.cfg = build(spec)
        self.alg.train_mode()
        self.obs = self.env.get_observations()
        self.times: list[float] = []
        self.collect: list[float] = []
        self.learn: list[float] = []
        self.peak_bytes: int | None = None
        self.iterate()  # warm-up: kernels compiled, CUDA graphs captured, storage's lazy buffers allocated

    def iterate(self) -> float:
        cuda = torch.device(self.env.device).type == "cuda"
        if cuda:
            torch.cuda.reset_peak_memory_stats(self.env.device)
        r = ppo_iteration(self.alg, self.env, self.obs, self.cfg["num_steps_per_env"])
        self.obs = r.obs
        if cuda:
            self.peak_bytes = max(self.peak_bytes or 0, torch.cuda.max_memory_allocated(self.env.device))
        self.times.append(r.collect_s + r.learn_s)
        self.collect.append(r.collect_s)
        self.learn.append(r.learn_s)
        return r.rollout_reward

    def info(self, last: int) -> dict:
        """Medians of the last `last` iterations, storage and peak memory, for the benchmark JSON."""
        storage = sum(storage_bytes(self.alg.storage).values())
        out = {
            "device": str(self.env.device),
            "device_name": device_name(torch.device(self.env.device)),
            "backend": BACKEND,
            "envs": ENVS,
            "num_steps_per_env": self.cfg["num_steps_per_env"],
            "torch_threads": torch.get_num_threads(),
            "iteration_s_median": statistics.median(self.times[-last:]),
            "collect_s_median": statistics.median(self.collect[-last:]),
            "learn_s_median": statistics.median(self.learn[-last:]),
            "iterations_timed": last,
            "rollout_storage_mib": storage / MIB,
            "rollout_storage_mib_at_target_envs": storage / ENVS * TARGET_ENVS / MIB,
            "target_s": TARGET_S,
            "target_envs": TARGET_ENVS,
        }
        if self.peak_bytes is not None:
            out["peak_cuda_mib"] = self.peak_bytes / MIB
        return out

    def close(self) -> None:
        self.env.sim.close()


def _spec(name: str, hmp: str) -> TrainSpec:
    sets = [f"sim.backend={BACKEND}", f"sim.device={DEVICE}", f"sim.num_envs={ENVS}"]
    sets += ["sim.threads=1"] if BACKEND == "mujoco" else []
    sets += [f"policy.hmp={hmp}"] if "rt_d8" in name else []
    return load_spec(TrainSpec, ROOT / f"specs/train/{name}.yaml", sets)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    n = torch.get_num_threads()
    if DEVICE == "cpu":
        torch.set_num_threads(1)
    hmp = os.environ.get("HMPZOO_BENCH_HMP")
    if hmp is None:
        torch.manual_seed(0)
        folder = tmp_path_factory.mktemp("hmp")
        model = HMP(HMPSpec())
        with torch.no_grad():
            model.rvq.embed.normal_(0.0, 0.1)  # codes of the size distillation gives (|y_hat| about 0.4)
        model.save_pretrained(folder)
        hmp = str(folder)
    out = {"hmp": _Run(_spec("velocity_rt_d8", hmp)), "joint": _Run(_spec("velocity_joint_baseline", hmp))}
    yield out
    for r in out.values():
        r.close()
    torch.set_num_threads(n)


def _check_target(benchmark) -> None:
    if benchmark.enabled and DEVICE.startswith("cuda") and ENVS >= TARGET_ENVS:
        median = benchmark.stats.stats.median
        assert median < TARGET_S, f"a PPO iteration through the HMP took {median:.3f} s (target {TARGET_S} s)"


def _timed(benchmark) -> int:
    """Iterations the benchmark just timed (one when disabled)."""
    return ROUNDS if benchmark.enabled else 1


def test_iteration_through_the_hmp(benchmark, runs) -> None:
    reward = benchmark.pedantic(runs["hmp"].iterate, rounds=ROUNDS, warmup_rounds=0)
    benchmark.extra_info.update(runs["hmp"].info(_timed(benchmark)), policy="code (HMP)")
    assert torch.isfinite(torch.tensor(reward))
    _check_target(benchmark)


def test_iteration_joint_baseline(benchmark, runs) -> None:
    reward = benchmark.pedantic(runs["joint"].iterate, rounds=ROUNDS, warmup_rounds=0)
    benchmark.extra_info.update(runs["joint"].info(_timed(benchmark)), policy="joint baseline")
    assert torch.isfinite(torch.tensor(reward))


def test_ratio_and_rollout_memory(benchmark, runs) -> None:
    """Interleaved medians, their ratio, and the storage of both (the code policy keeps 8 + 1 floats a step for its
    actions and log pi_old(a), the Gaussian 29 + 29 + 29 for actions, mean and std). The benchmark times one pair
    (an HMP iteration, then a joint one)."""
    hmp, joint = runs["hmp"], runs["joint"]

    def pair() -> None:
        hmp.iterate()
        joint.iterate()

    benchmark.pedantic(pair, rounds=ROUNDS, warmup_rounds=0)
    k = _timed(benchmark)
    t_hmp, t_joint = statistics.median(hmp.times[-k:]), statistics.median(joint.times[-k:])
    s_hmp, s_joint = storage_bytes(hmp.alg.storage), storage_bytes(joint.alg.storage)
    T, N = hmp.cfg["num_steps_per_env"], ENVS
    dist = hmp.alg.get_policy().distribution
    assert s_hmp["actions"] == T * N * dist.num_stages * 4
    assert s_hmp["distribution_params"] == T * dist.stored_bytes_per_step(N)
    assert s_joint["distribution_params"] == T * N * 2 * 29 * 4
    mb = 1 << 20
    lines = [
        f"device {device_name(torch.device(hmp.env.device))}, backend {BACKEND}, {N} envs, T = {T}",
        f"one PPO iteration: HMP {t_hmp:.3f} s, joint baseline {t_joint:.3f} s, ratio {t_hmp / t_joint:.2f}",
        f"rollout storage: HMP {sum(s_hmp.values()) / mb:.1f} MiB, joint {sum(s_joint.values()) / mb:.1f} MiB "
        f"(of which observations {sum(v for k, v in s_hmp.items() if k.startswith('observations')) / mb:.1f} MiB; "
        f"at {TARGET_ENVS} envs: HMP {sum(s_hmp.values()) / N * TARGET_ENVS / mb:.0f} MiB, "
        f"joint {sum(s_joint.values()) / N * TARGET_ENVS / mb:.0f} MiB)",
    ]
    if hmp.peak_bytes is not None:
        lines.append(f"peak CUDA memory in an iteration: HMP {hmp.peak_bytes / mb:.0f} MiB, "
                     f"joint {joint.peak_bytes / mb:.0f} MiB")  # fmt: skip
    print("\n" + "\n".join(lines))
    benchmark.extra_info.update(
        hmp=hmp.info(k),
        joint=joint.info(k),
        hmp_iteration_s=t_hmp,
        joint_iteration_s=t_joint,
        ratio_hmp_over_joint=t_hmp / t_joint,
        storage_bytes_hmp=s_hmp,
        storage_bytes_joint=s_joint,
        machine=machine_info(str(hmp.env.device)),
    )
    assert t_hmp > 0 and t_joint > 0
