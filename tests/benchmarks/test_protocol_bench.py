"""Wall time of the `velocity_tracking` protocol through the real runner with a paper-sized code policy, and its floor.

The protocol is the shipped spec (`specs/protocols/velocity_tracking.yaml`) with `num_envs` and `duration_s`
overridden from the environment (unchanged at 1,024 and 30 s: 1,536,000 control steps); the run settings are
the shipped sim spec of the backend (`specs/sim/mujoco_cpu.yaml` or `warp_gpu.yaml`, device overridden). The
policy is a code policy over a paper-size HMP (M = 8, K = 1024, d = 128), both with random weights, saved as
`hmpzoo train` exports one (`CodePolicy.save_pretrained`, the HMP copied into `policy/hmp/`) and loaded by
reference, so `run_protocol` runs what `hmpzoo eval` runs: sim build, policy load, every env step with
the policy's forward (F's 8 x 1024 logits, the HMP's history encoder, P and decoder), the tables and the
bootstrap aggregates. A random policy falls within about a second (as the built-in policies do), so its
envs reset often: more reset work than a trained walking policy, never less.

One warm-up run of two control steps at the same size comes first (warp kernels loaded, CUDA graphs
captured, cuBLAS up), so the timed run excludes one-time compilation. In the same process the physics
floor is measured at the same env count, backend and solver settings (`hmpzoo.sim.bench.run_bench`:
standing at the keyframe, its median round, torch threads as `hmpzoo sim bench` sets them): raw physics
alone (`raw`: threaded mj_step / mjw.step x substeps; the floor), the full sim step with p_t and history
(`full`) and, for mujoco, the one-thread rate x threads (`reference`). Also timed: the policy's `act`
alone on one batch of observations. Everything is written to the benchmark JSON's `extra_info`.

    HMPZOO_BENCH_ENVS=1024 HMPZOO_BENCH_DURATION_S=30 HMPZOO_BENCH_BACKEND=warp HMPZOO_BENCH_DEVICE=cuda \\
        pytest tests/benchmarks/test_protocol_bench.py --benchmark-enable -s --benchmark-json $OUT/protocol.json

    HMPZOO_BENCH_ENVS          rollouts (default 4)
    HMPZOO_BENCH_DURATION_S    seconds a rollout (default 1.0)
    HMPZOO_BENCH_BACKEND       mujoco | warp (default: warp on CUDA, else mujoco)
    HMPZOO_BENCH_DEVICE        cpu | cuda (default cpu)
    HMPZOO_BENCH_POLICY        a policy reference to time instead (default: the random code policy above)
    HMPZOO_BENCH_FLOOR_STEPS   control steps a round of the floor (default 100)
    HMPZOO_BENCH_FLOOR_ROUNDS  rounds of the floor (default 3)
    HMPZOO_BENCH_THREADS       torch threads (default: the session's one thread, tests/conftest.py; the mujoco
                               backend's physics workers use every core either way)

Targets: the full protocol (1,024 x 30 s) under 60 s on the H100 (warp) and under 5 min on the 2-core CPU
(mujoco), policy inference included; checked on the whole `run_protocol` call (start-up after the warm-up,
rollout, aggregates) when benchmarks are enabled at full size. With benchmarks disabled (the default tier)
4 envs x 1 s run once on CPU, as a smoke test of the whole path.
"""

from __future__ import annotations

import os
import statistics
import time
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from hmpzoo.eval.policies import load_policy
from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.runner import run_protocol
from hmpzoo.models.code_policy import CodePolicy
from hmpzoo.models.config import CodePolicySpec, HMPSpec
from hmpzoo.models.hmp import HMP
from hmpzoo.sim.bench import machine_info, run_bench
from hmpzoo.sim.config import SimSpec
from hmpzoo.specs.loader import load_spec
from hmpzoo.specs.run import RunSpec
from hmpzoo.utils.devices import device_name

ROOT = Path(__file__).resolve().parents[2]
DEVICE = os.environ.get("HMPZOO_BENCH_DEVICE", "cpu")
CUDA = torch.device(DEVICE).type == "cuda"
BACKEND = os.environ.get("HMPZOO_BENCH_BACKEND", "warp" if CUDA else "mujoco")
ENVS = int(os.environ.get("HMPZOO_BENCH_ENVS", "4"))
DURATION_S = float(os.environ.get("HMPZOO_BENCH_DURATION_S", "1.0"))
POLICY = os.environ.get("HMPZOO_BENCH_POLICY")
FLOOR_STEPS = int(os.environ.get("HMPZOO_BENCH_FLOOR_STEPS", "100"))
FLOOR_ROUNDS = int(os.environ.get("HMPZOO_BENCH_FLOOR_ROUNDS", "3"))
THREADS = os.environ.get("HMPZOO_BENCH_THREADS")
FULL_ENVS, FULL_DURATION_S = 1024, 30.0
TARGET_S = 60.0 if CUDA else 300.0
COMMAND_DIM = 3  # the velocity task's command c_t = [vx*, vy*, wz*]
MIB = 1 << 20


def _sync() -> None:
    if CUDA:
        torch.cuda.synchronize(torch.device(DEVICE))


def _code_policy(root: Path, active_depth: int) -> Path:
    """A code policy (F: 512-256-128 -> 8 x 1024 logits) over a paper-size HMP, random weights, exported folder."""
    torch.manual_seed(0)
    spec = HMPSpec()
    hmp = HMP(spec)
    with torch.no_grad():
        hmp.rvq.embed.normal_(0.0, 0.1)  # codes of the size distillation gives (|y_hat| about 0.4)
    hmp.save_pretrained(root / "hmp")
    dims = {"obs": spec.obs_dim, "eta": spec.history.out_dim, "command": COMMAND_DIM,
            "stages": spec.rvq.stages, "codes": spec.rvq.codes}  # fmt: skip
    policy = CodePolicy(CodePolicySpec(hmp=str(root / "hmp")).hidden_dims, dims, active_depth)
    policy.hmp_meta = {"source": "random paper-size HMP (benchmark)", "estimator": spec.rvq.estimator}
    policy.contract = {"training": {"task": "velocity (untrained: random weights)"}}
    policy.save_pretrained(root / "policy", root / "hmp")
    return root / "policy"


@pytest.fixture(scope="module")
def threads():
    n = torch.get_num_threads()
    if THREADS:
        torch.set_num_threads(int(THREADS))
    yield torch.get_num_threads()
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def protocol():
    return load_protocol("velocity_tracking", [f"num_envs={ENVS}", f"duration_s={DURATION_S}"])


@pytest.fixture(scope="module")
def policy_ref(tmp_path_factory, protocol) -> str:
    if POLICY:
        return POLICY
    return str(_code_policy(tmp_path_factory.mktemp("code_policy"), protocol.velocity_tracking.active_depth))


def _run_spec() -> RunSpec:
    name = "warp_gpu" if BACKEND == "warp" else "mujoco_cpu"
    return load_spec(RunSpec, ROOT / f"specs/sim/{name}.yaml", [f"sim.backend={BACKEND}", f"sim.device={DEVICE}"])


def _policy_act_s(ref: str, n: int, calls: int = 20) -> float:
    """Median seconds of one `policy.act` on a batch of n random observations (inference mode, synchronised)."""
    device = torch.device(DEVICE)
    policy = load_policy(ref, device)
    s = HMPSpec()
    groups = {"proprio": (s.obs_dim,), "history": (s.history.length, s.obs_dim), "command": (COMMAND_DIM,)}
    obs = TensorDict({k: torch.randn(n, *d, device=device) for k, d in groups.items()}, batch_size=[n], device=device)
    times = []
    with torch.inference_mode():
        for i in range(calls + 2):
            _sync()
            t = time.perf_counter()
            policy.act(obs)
            _sync()
            if i >= 2:
                times.append(time.perf_counter() - t)
    return statistics.median(times)


def test_velocity_tracking_protocol(benchmark, protocol, policy_ref: str, threads: int) -> None:
    run = _run_spec()
    dt = run.sim.control_dt
    steps = round(protocol.duration_s / dt)
    control_steps = protocol.num_envs * steps
    full_size = protocol.num_envs >= FULL_ENVS and protocol.duration_s >= FULL_DURATION_S

    t = time.perf_counter()
    run_protocol(protocol.model_copy(update={"duration_s": 2 * dt}), policy_ref, run)  # warm-up, same size
    warmup_s = time.perf_counter() - t

    wall: list[float] = []

    def timed():
        if CUDA:
            torch.cuda.reset_peak_memory_stats(torch.device(DEVICE))
        _sync()
        t0 = time.perf_counter()
        r = run_protocol(protocol, policy_ref, run)
        _sync()
        wall.append(time.perf_counter() - t0)
        return r

    result = benchmark.pedantic(timed, rounds=1, warmup_rounds=0)
    wall_s, rollout_s = wall[-1], result.provenance.wall_time_s
    peak = torch.cuda.max_memory_allocated(torch.device(DEVICE)) if CUDA else None

    # the floor: same envs, backend and solver settings as the protocol's sim
    floor_sim = SimSpec(backend=BACKEND, device=DEVICE, num_envs=protocol.num_envs, threads=run.sim.threads)
    assert run.sim.model_copy(update={"num_envs": protocol.num_envs}) == floor_sim, "the floor would differ"
    bench = run_bench(BACKEND, protocol.num_envs, steps=FLOOR_STEPS, device=DEVICE, threads=run.sim.threads,
                      rounds=FLOOR_ROUNDS, robot_spec=run.robot)  # fmt: skip
    act_s = _policy_act_s(policy_ref, protocol.num_envs)

    floor_s, floor_full_s = control_steps / bench.raw, control_steps / bench.full
    aggregates = {a.name: a.value for a in result.aggregates}
    info = {
        "protocol": protocol.name,
        "protocol_sha256": protocol.content_hash(),
        "full_size": full_size,
        "num_envs": protocol.num_envs,
        "duration_s": protocol.duration_s,
        "control_steps_per_env": steps,
        "control_steps": control_steps,
        "policy": POLICY or "random paper-size code policy (M=8, K=1024, d=128)",
        "backend": BACKEND,
        "device": DEVICE,
        "device_name": device_name(torch.device(DEVICE)),
        "torch_threads": threads,
        "physics_threads": bench.threads,
        "warmup_s": warmup_s,
        "wall_s": wall_s,  # the whole run_protocol call after the warm-up
        "rollout_s": rollout_s,  # provenance.wall_time_s: the rollout and its tables, without start-up or aggregates
        "control_steps_per_s": control_steps / wall_s,
        "rollout_control_steps_per_s": control_steps / rollout_s,
        "floor_raw_control_steps_per_s": bench.raw,
        "floor_full_step_control_steps_per_s": bench.full,
        "floor_s": floor_s,  # physics alone at the measured raw rate
        "floor_full_step_s": floor_full_s,  # sim.step + p_t + history at the measured rate
        # mujoco: one-thread mj_step x threads (the sim bench's reference, `hmpzoo sim bench`); warp: raw again
        "floor_reference_control_steps_per_s": bench.reference,
        "floor_reference_s": control_steps / bench.reference,
        "wall_over_floor": wall_s / floor_s,
        "rollout_over_floor": rollout_s / floor_s,
        "policy_act_ms": act_s * 1e3,  # one act() on num_envs observations
        "policy_s_estimate": act_s * steps,
        "target_s": TARGET_S,
        "aggregates": aggregates,
        "floor_bench": bench.to_dict(),
        "machine": machine_info(DEVICE),
    }
    if peak is not None:
        info["peak_cuda_mib"] = peak / MIB  # torch's allocator only: warp's own pool is not in it
        free, total = torch.cuda.mem_get_info(torch.device(DEVICE))
        info["cuda_device_used_mib_at_end"] = (total - free) / MIB  # everything on the card now, warp's pool included
    benchmark.extra_info.update(info)
    print(f"\n{protocol.name} {protocol.num_envs} x {protocol.duration_s:g} s ({control_steps:,} control steps), "
          f"{BACKEND} on {info['device_name']}: {wall_s:.2f} s ({rollout_s:.2f} s rollout, "
          f"{control_steps / wall_s:,.0f} control steps/s); physics floor {floor_s:.2f} s at "
          f"{bench.raw:,.0f}/s (full step {floor_full_s:.2f} s), ratio {wall_s / floor_s:.2f}; policy act "
          f"{act_s * 1e3:.2f} ms x {steps} steps = {act_s * steps:.2f} s")  # fmt: skip

    episodes = result.tables["episodes"]
    assert len(episodes.rows) == protocol.num_envs
    assert result.protocol.sha256 == protocol.content_hash()
    assert rollout_s <= wall_s
    if benchmark.enabled and full_size and (BACKEND == "warp") == CUDA:
        where = "the H100 (warp)" if CUDA else "the CPU (mujoco)"
        assert wall_s < TARGET_S, f"velocity_tracking took {wall_s:.1f} s on {where} (target {TARGET_S:.0f} s)"
