"""Run evaluation protocols: build the env a protocol needs, roll out a policy, return a Result.

Each protocol task has one rollout function (policy, sim, protocol) -> tables of per-episode
rows; aggregates, confidence intervals and provenance are added here, the same for all.

Several ranks (torchrun, `hmpzoo.distributed`): a protocol of `num_envs` rollouts runs as N shards. Rank r
rolls out the protocol with `num_envs / N` envs, the protocol's seed and the env offset `r * num_envs / N`,
its rows get the global env index `r * num_envs / N + env`, and rank 0 merges the shards (`merge_shards`),
computes the aggregates and writes the result. Every env draws from its own random stream keyed by the seed
and its global index (`hmpzoo.envs.random`), and on the mujoco backend each env's physics is computed from
its own state alone, so a sharded result equals the one-process run of all `num_envs` envs row for row
(bit for bit where the policy's forward gives a row the same numbers whatever the batch size; the test
checks it). warp on GPUs is not bitwise deterministic: there the shards agree within the CIs.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from hmpzoo import distributed
from hmpzoo.cli.errors import UserError
from hmpzoo.eval import codebook, navigation, recovery, speed_progression, tracking_fidelity, velocity_tracking
from hmpzoo.eval.policies import Policy, load_policy
from hmpzoo.eval.protocol import ProtocolSpec
from hmpzoo.eval.report import write_report
from hmpzoo.eval.results import Result, Table, collect_provenance, make_result, write_result
from hmpzoo.sim import make_sim
from hmpzoo.specs.run import RunSpec
from hmpzoo.utils.devices import device_name

Rollout = Callable[..., dict[str, Table]]
ROLLOUTS: dict[str, Rollout] = {
    "velocity_tracking": velocity_tracking.run,
    "speed_progression": speed_progression.run,
    "navigation": navigation.run,
    "recovery": recovery.run,
    "tracking_fidelity": tracking_fidelity.run,
    "codebook": codebook.run,
}

# A table without an `env` column (codebook's per-stage statistics over all rollouts) cannot be merged from
# shards: its protocol runs in one process only.
UNSHARDABLE = {"codebook": "its `stages` table holds statistics over all rollouts together"}


def local_num_envs(protocol: ProtocolSpec) -> int:
    """This rank's share of the protocol's envs; UserError (one line) if the protocol cannot be split over the
    ranks of the process group (its task, or its env count)."""
    world = distributed.world_size()
    if world > 1 and protocol.task in UNSHARDABLE:
        raise UserError(f"protocol {protocol.name} cannot be split across {world} ranks: "
                        f"{UNSHARDABLE[protocol.task]}; run it in one process")  # fmt: skip
    return distributed.shard_num_envs(protocol.num_envs)


def run_protocol(protocol: ProtocolSpec, policy_ref: str | Policy, run: RunSpec | None = None) -> Result:
    """Score a policy (reference or loaded) on `protocol` with the robot and backend of `run`.

    The number of envs is the protocol's, not `run.sim.num_envs`. Under torchrun every rank runs its shard
    (module docstring) and every rank returns the same Result, built by rank 0; only the caller's rank 0
    should write it.
    """
    run = run or RunSpec()
    if protocol.task not in ROLLOUTS:
        raise UserError(f"protocol {protocol.name}: task {protocol.task!r} has no runner yet "
                        f"(runnable: {', '.join(ROLLOUTS)})")  # fmt: skip
    distributed.init(distributed.rank_device(run.sim))
    world = distributed.world_size()
    local_envs = local_num_envs(protocol)
    shard = protocol if world == 1 else protocol.model_copy(update={"num_envs": local_envs})
    sim_spec = distributed.shard_sim(run.sim.model_copy(update={"num_envs": protocol.num_envs}))
    sim = make_sim(run.robot, sim_spec)
    policy = load_policy(policy_ref, sim.device) if isinstance(policy_ref, str) else policy_ref
    t0 = time.monotonic()
    try:
        tables = ROLLOUTS[protocol.task](policy, sim, shard)
    finally:
        sim.close()
    notes = ""
    shards = distributed.gather_objects(tables) if world > 1 else [tables]
    if world > 1 and not distributed.is_main():
        return distributed.broadcast_object(None)
    tables = merge_shards(shards, local_envs)  # one process too: the same row order however it was run
    if world > 1:
        notes = (f"sharded over {world} ranks (torchrun): rank r ran global envs r * {local_envs} .. "
                 f"r * {local_envs} + {local_envs - 1}")  # fmt: skip
    provenance = collect_provenance(
        backend=sim_spec.backend,
        device=device_name(sim.device),
        seeds=[protocol.seed],
        wall_time_s=time.monotonic() - t0,
        dataset=getattr(policy, "dataset", "none (built-in policy, no training)"),
        checkpoints=policy.checkpoints,
        command=" ".join(["hmpzoo", *sys.argv[1:]]),
    )
    result = make_result(protocol, tables, provenance, label=policy.name, notes=notes)
    return distributed.broadcast_object(result) if world > 1 else result


def merge_shards(shards: list[dict[str, Table]], local_envs: int) -> dict[str, Table]:
    """The tables of N shards (rank order, `local_envs` envs each) as one run's: global env indices.

    A table with an `env` column: rank r's env e becomes r * local_envs + e, and the rows are ordered by
    (k, global env), k counting the rows of that env before it in its shard; that is the order one
    process writes (e.g. speed_progression: all envs at v*_0, then all at v*_1, ...), and `run_protocol` puts
    one process's tables through it too, so that a result's rows are in this order however it was sharded
    (recovery's falls, listed env by env, are reordered). A table without one: kept as it is from a single
    shard, else ValueError.
    """
    merged: dict[str, Table] = {}
    for name, first in shards[0].items():
        parts = [s[name] for s in shards]
        if any(p.columns != first.columns for p in parts):
            raise ValueError(f"table {name!r}: the shards' columns differ")
        if not any(c.name == "env" for c in first.columns):
            if len(parts) == 1:
                merged[name] = first
                continue
            raise ValueError(f"table {name!r} has no env column: it cannot be merged from shards")
        keyed = []
        for rank, part in enumerate(parts):
            seen: dict[int, int] = {}
            for row in part.rows:
                env = int(row["env"])
                if not 0 <= env < local_envs:
                    raise ValueError(f"table {name!r}: rank {rank} has env {env}, outside 0..{local_envs - 1}")
                k = seen.get(env, 0)
                seen[env] = k + 1
                keyed.append(((k, rank * local_envs + env), {**row, "env": rank * local_envs + env}))
        keyed.sort(key=lambda kr: kr[0])
        merged[name] = Table(columns=first.columns, rows=[r for _, r in keyed])
    return merged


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
