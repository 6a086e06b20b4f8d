"""Run evaluation protocols: build the env a protocol needs, roll out a policy, return a Result.

Each protocol task has one rollout function (policy, sim, protocol) -> tables of per-episode
rows; aggregates, confidence intervals and provenance are added here, the same for all.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from hmpzoo.cli.errors import UserError
from hmpzoo.eval import codebook, navigation, recovery, speed_progression, tracking_fidelity, velocity_tracking
from hmpzoo.eval.policies import Policy, load_policy
from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.eval.report import write_report
from hmpzoo.eval.results import Result, Table, collect_provenance, make_result, write_result
from hmpzoo.sim import make_sim
from hmpzoo.specs.run import RunSpec
from hmpzoo.train.ppo import device_name

Rollout = Callable[..., dict[str, Table]]
ROLLOUTS: dict[str, Rollout] = {
    "velocity_tracking": velocity_tracking.run,
    "speed_progression": speed_progression.run,
    "navigation": navigation.run,
    "recovery": recovery.run,
    "tracking_fidelity": tracking_fidelity.run,
    "codebook": codebook.run,
}


def run_protocol(protocol: ProtocolSpec, policy_ref: str | Policy, run: RunSpec | None = None) -> Result:
    """Score a policy (reference or loaded) on `protocol` with the robot and backend of `run`.

    The number of envs is the protocol's, not `run.sim.num_envs`.
    """
    run = run or RunSpec()
    if protocol.task not in ROLLOUTS:
        raise UserError(f"protocol {protocol.name}: task {protocol.task!r} has no runner yet "
                        f"(runnable: {', '.join(ROLLOUTS)})")  # fmt: skip
    sim_spec = run.sim.model_copy(update={"num_envs": protocol.num_envs})
    sim = make_sim(run.robot, sim_spec)
    policy = load_policy(policy_ref, sim.device) if isinstance(policy_ref, str) else policy_ref
    t0 = time.monotonic()
    try:
        tables = ROLLOUTS[protocol.task](policy, sim, protocol)
    finally:
        sim.close()
    provenance = collect_provenance(
        backend=sim_spec.backend,
        device=device_name(sim.device),
        seeds=[protocol.seed],
        wall_time_s=time.monotonic() - t0,
        dataset=getattr(policy, "dataset", "none (built-in policy, no training)"),
        checkpoints=policy.checkpoints,
        command=" ".join(["hmpzoo", *sys.argv[1:]]),
    )
    return make_result(protocol, tables, provenance, label=policy.name)


def slug(ref: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in ref)


def write_outputs(result: Result, out_dir: Path, report: bool, duration_s: float) -> Path:
    """result.json (+ report.md and plots) into out_dir, all or nothing: a temp folder renamed at the end."""
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.", dir=out_dir.parent))
    try:
        write_result(result, tmp)
        if report:
            write_report(result, tmp, duration_s=duration_s)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir / "result.json"
