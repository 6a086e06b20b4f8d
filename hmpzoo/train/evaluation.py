"""Evaluation during training: a protocol scored on the run's saved policy every `evaluation.interval` iterations.

At each such iteration training saves the checkpoint (PPO, `hmpzoo.train.ppo`: run_dir/policy; distillation,
`hmpzoo.train.distill`: run_dir/hmp, the expert beside it) and scores it exactly as `hmpzoo eval` would
(`run_protocol`: the protocol's envs, seed and duration, the run's robot and backend). The run folder gains

- `evals/<protocol>/it<NNNNNN>/result.json` (+ report.md): the full result of each evaluation;
- `eval_log.csv`: one row per evaluation, the iteration, the protocol's aggregates with their 95% CIs
  (`<metric>`, `<metric>_ci_low`, `<metric>_ci_high`) and the evaluation's wall time;
- `eval_curves.png` (redrawn by `hmpzoo train` after each chunk, `hmpzoo.train.curves.plot_eval_log`).

So "train until the fidelity metrics flatten" reads off one plot. The evaluations' wall time is left out of the
training throughput (the log's `steps_per_s` and the chunk's env steps/s), and a chunk's `--max-minutes` is
checked between iterations, so an evaluation can run past it by its own duration. A chunk cut off during an
evaluation (the policy is saved first) resumes by scoring that checkpoint before it trains on
(`missing_evaluation`).
"""

from __future__ import annotations

import csv
import math
import time
from pathlib import Path

from hmpzoo import distributed
from hmpzoo.cli.errors import UserError
from hmpzoo.eval.protocol import ProtocolSpec, load_protocol
from hmpzoo.eval.results import Result
from hmpzoo.eval.runner import local_num_envs, run_protocol, write_outputs
from hmpzoo.specs.run import RunSpec
from hmpzoo.train.config import TrainEvalSpec
from hmpzoo.train.csv_log import CsvLog

EVAL_LOG, EVALS_DIR = "eval_log.csv", "evals"


# Which protocols score which trained policy: the command a protocol feeds must be the one the policy was
# trained to follow (tracking: a motion command; velocity, recovery: a velocity command; navigation: a goal).
PROTOCOLS_FOR = {
    "expert": ("tracking_fidelity",),
    "hmp": ("tracking_fidelity", "codebook"),
    "velocity": ("velocity_tracking", "speed_progression"),
    "recovery": ("recovery", "velocity_tracking", "speed_progression"),
    "navigation": ("navigation",),
}


def load_evaluation(spec: TrainEvalSpec | None, trains: str) -> ProtocolSpec | None:
    """The protocol of a spec's `evaluation:` (None for none), checked before any training: an unknown name, a
    protocol that does not score what the run trains (`trains`, a key of PROTOCOLS_FOR), or one that cannot be
    split over this run's ranks stops the run before it starts, not at its first evaluation. Call after
    `distributed.init`."""
    if spec is None:
        return None
    protocol = load_protocol(spec.protocol)
    if protocol.task not in PROTOCOLS_FOR[trains]:
        raise UserError(f"evaluation: protocol {protocol.name} (task {protocol.task}) cannot score what this run "
                        f"trains ({trains}); choose one of task {' or '.join(PROTOCOLS_FOR[trains])}")  # fmt: skip
    local_num_envs(protocol)
    return protocol


def missing_evaluation(run_dir: Path, iteration: int, spec: TrainEvalSpec | None) -> bool:
    """Whether `iteration` is an evaluation iteration whose row `eval_log.csv` lacks (a chunk cut off while it
    scored the checkpoint saved there). Every rank reads the same file."""
    if spec is None or iteration == 0 or iteration % spec.interval != 0:
        return False
    path = run_dir / EVAL_LOG
    if not path.is_file():
        return True
    with open(path, newline="") as f:
        return not any(row.get("iteration") == str(iteration) for row in csv.DictReader(f))


def eval_row(iteration: int, result: Result, wall_s: float) -> dict:
    """One `eval_log.csv` row: the iteration, each aggregate's value and CI (NaN where none), the wall time."""
    row: dict = {"iteration": iteration, "protocol": result.protocol.name}
    for a in result.aggregates:
        row[a.name] = math.nan if a.value is None else a.value
        row[f"{a.name}_ci_low"] = math.nan if a.ci_low is None else a.ci_low
        row[f"{a.name}_ci_high"] = math.nan if a.ci_high is None else a.ci_high
    row["eval_s"] = round(wall_s, 2)
    return row


def last_evaluation(log_csv: Path, metrics: int = 3) -> str:
    """One line for the console: the last row of an `eval_log.csv`, its first `metrics` metrics with their CIs."""
    with open(log_csv, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return "no evaluation yet"
    row = rows[-1]
    names = [k for k in row if k not in ("iteration", "protocol", "eval_s") and not k.endswith(("_ci_low", "_ci_high"))]
    parts = []
    for k in names[:metrics]:
        low, high = row.get(f"{k}_ci_low"), row.get(f"{k}_ci_high")
        parts.append(f"{k} {row[k]}" + (f" [{low}, {high}]" if low not in (None, "", "nan") else ""))
    return f"iteration {row['iteration']}, {row['protocol']}: " + ", ".join(parts)


def evaluate_and_log(run_dir: Path, policy_dir: Path, iteration: int, protocol: ProtocolSpec, run: RunSpec,
                     log: CsvLog | None) -> float:  # fmt: skip
    """Score the checkpoint just saved in `policy_dir` on `protocol`, every rank its shard once all ranks can see
    rank 0's save; rank 0 writes the result under run_dir/evals and appends its row to `log` (its eval_log.csv;
    None on other ranks). Returns the evaluation's wall time."""
    distributed.barrier()
    t0 = time.monotonic()
    result = run_protocol(protocol, str(policy_dir), run)
    wall = time.monotonic() - t0
    if distributed.is_main():
        write_outputs(result, run_dir / EVALS_DIR / protocol.name / f"it{iteration:06d}", True, protocol.duration_s)
        log.write(eval_row(iteration, result, wall))
    return wall
