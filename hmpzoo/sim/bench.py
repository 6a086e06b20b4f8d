"""`hmpzoo sim bench`: throughput of the full control step against the raw physics, in one run.

Protocol. Every env starts at the nominal keyframe and holds it with the PD loop
(targets = nominal pose) for `episode_steps` control steps (0.5 s: standing, both
feet in contact, the heaviest contact load of normal use), then is reset to the
keyframe; resets are not timed. Each measured variant runs `steps` control steps
under that protocol, the variants alternate for `rounds` rounds (so a busy
machine slows all of them alike) and each reports its median round.

Rates are env control steps per second (num_envs x control steps / s); physics
steps per second are `substeps` times that.

- full: `sim.step` (physics, NaN check, state copies, derived tensors, contacts)
  + p_t (`hmpzoo.tasks.observations.proprio_clean`) + the history push.
- mujoco raw_threaded: ctrl + `mj_step` x substeps for every env on the same
  thread pool; raw_single: the same on one thread. The issue's target compares
  full with raw_single x threads.
- warp raw: ctrl + `mjw.step` x substeps (one CUDA graph on GPU).

`full_vs_reference` is the issue's ratio (mujoco: full / (raw_single x threads));
it assumes the cores are free. `full_vs_raw` compares with the threaded raw rate
measured alongside, which a busy machine slows alike. `best` repeats the figures
for the fastest round of each variant (the least disturbed on a shared machine).
"""

from __future__ import annotations

import platform
import statistics
import time
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from importlib import metadata

import torch

from hmpzoo.assets.config import RobotSpec
from hmpzoo.assets.robot import Robot
from hmpzoo.sim import make_sim
from hmpzoo.sim.base import Sim
from hmpzoo.sim.config import SimSpec


@dataclass
class BenchResult:
    """One bench run. Rates: env control steps per second (median round)."""

    backend: str
    device: str
    num_envs: int
    steps: int
    rounds: int
    substeps: int
    threads: int  # mujoco: physics worker threads; warp: 0
    torch_threads: int
    full: float  # physics + p_t + history
    raw: float  # mujoco: threaded mj_step; warp: mjw.step graph
    raw_single: float | None = None  # mujoco: mj_step on one thread
    reference: float = 0.0  # mujoco: raw_single x threads; warp: raw
    full_vs_reference: float = 0.0
    full_vs_raw: float = 0.0  # robust to a busy machine: both sides share the same cores
    best: dict = field(default_factory=dict)  # the fastest round of each variant and its ratios
    rounds_full: list[float] = field(default_factory=list)
    rounds_raw: list[float] = field(default_factory=list)
    rounds_raw_single: list[float] = field(default_factory=list)
    machine: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return asdict(self)


def machine_info(device: str) -> dict:
    """CPU model, cores, GPU name (CUDA devices), versions, the UTC time and the hmpzoo commit measured
    (`git_commit`, `git_dirty` from `hmpzoo.eval.results.git_state`: HMPZOO_GIT_COMMIT in an unpacked archive)."""
    from hmpzoo.eval.results import git_state
    from hmpzoo.sim.mujoco_backend import available_cores

    info = {
        "cpu": _cpu_model(),
        "cores": available_cores(),
        "python": platform.python_version(),
        "date_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
    }
    if device.startswith("cuda") and torch.cuda.is_available():
        info["gpu"] = torch.cuda.get_device_name(torch.device(device))
    for pkg in ("mujoco", "mujoco-warp", "warp-lang", "torch", "numpy"):
        try:
            info[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            info[pkg] = None
    info["git_commit"], info["git_dirty"] = git_state()
    return info


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def run_bench(
    backend: str = "mujoco",
    num_envs: int = 64,
    steps: int = 100,
    device: str | None = None,
    threads: int = 0,
    rounds: int = 3,
    episode_steps: int = 25,
    torch_threads: int | None = None,
    robot_spec: RobotSpec | None = None,
) -> BenchResult:
    """Measure full and raw rates of one backend in one process; see the module docstring.

    torch_threads: torch's intra-op threads during the run (default: 1 for mujoco, whose
    worker threads own the cores; torch's default for warp). Restored afterwards.
    """
    from hmpzoo.tasks.observations import PROPRIO_DIM, History, proprio_clean

    device = device or ("cuda" if backend == "warp" and torch.cuda.is_available() else "cpu")
    spec = SimSpec(backend=backend, device=device, num_envs=num_envs, threads=threads)
    robot_spec = robot_spec or RobotSpec()
    robot = Robot.build(robot_spec, spec)
    prev_threads = torch.get_num_threads()
    torch.set_num_threads(torch_threads or (1 if backend == "mujoco" else prev_threads))
    sim = make_sim(robot_spec, spec, robot=robot)
    try:
        n, ids = num_envs, torch.arange(num_envs, device=sim.device)
        targets = torch.as_tensor(robot.nominal_qpos[7:], dtype=torch.float32, device=sim.device)
        targets = targets.expand(n, -1).contiguous()
        last_action = torch.zeros(n, targets.shape[1], device=sim.device)
        history = History(n, 10, PROPRIO_DIM, sim.device)

        def full() -> None:
            sim.step(targets)
            history.push(proprio_clean(sim, last_action))

        variants: dict[str, object] = {"full": full}
        if backend == "mujoco":
            variants["raw"] = lambda: sim.raw_physics_step(targets, parallel=True)
            variants["raw_single"] = lambda: sim.raw_physics_step(targets, parallel=False)
        else:
            variants["raw"] = lambda: sim.raw_physics_step(targets)

        for fn in variants.values():  # warm-up: compiles warp kernels, captures graphs
            sim.reset_nominal(ids)
            for _ in range(2):
                fn()
        rates: dict[str, list[float]] = {k: [] for k in variants}
        for _ in range(rounds):
            for name, fn in variants.items():
                rates[name].append(n * steps / _timed(sim, fn, steps, episode_steps, ids))
        med = {k: statistics.median(v) for k, v in rates.items()}
        used_threads = getattr(sim, "threads", 0)
        reference = med["raw_single"] * used_threads if backend == "mujoco" else med["raw"]
        return BenchResult(
            backend=backend,
            device=str(sim.device),
            num_envs=n,
            steps=steps,
            rounds=rounds,
            substeps=spec.substeps,
            threads=used_threads,
            torch_threads=torch.get_num_threads(),
            full=med["full"],
            raw=med["raw"],
            raw_single=med.get("raw_single"),
            reference=reference,
            full_vs_reference=med["full"] / reference,
            full_vs_raw=med["full"] / med["raw"],
            best=_best(rates, used_threads if backend == "mujoco" else None),
            rounds_full=rates["full"],
            rounds_raw=rates["raw"],
            rounds_raw_single=rates.get("raw_single", []),
            machine=machine_info(str(sim.device)),
        )
    finally:
        sim.close()
        torch.set_num_threads(prev_threads)


def _best(rates: dict[str, list[float]], threads: int | None) -> dict:
    """Fastest round of each variant (the least disturbed on a shared machine) and the two ratios."""
    best = {k: max(v) for k, v in rates.items()}
    ref = best["raw_single"] * threads if threads else best["raw"]
    return {
        **best,
        "reference": ref,
        "full_vs_reference": best["full"] / ref,
        "full_vs_raw": best["full"] / best["raw"],
    }


def _timed(sim: Sim, fn, steps: int, episode_steps: int, ids: torch.Tensor) -> float:
    """Seconds spent in `steps` calls of fn, resetting to nominal every episode_steps (untimed)."""
    sync = getattr(sim, "synchronize", lambda: None)
    total, done = 0.0, 0
    while done < steps:
        sim.reset_nominal(ids)
        k = min(episode_steps, steps - done)
        sync()
        t0 = time.perf_counter()
        for _ in range(k):
            fn()
        sync()
        total += time.perf_counter() - t0
        done += k
    return total
