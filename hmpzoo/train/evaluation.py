"""Evaluation during training: a protocol scored on the run's saved policy every `evaluation.interval` iterations.

At each such iteration training saves the checkpoint (PPO, `hmpzoo.train.ppo`: run_dir/policy; distillation,
`hmpzoo.train.distill`: run_dir/hmp, the expert beside it) and scores it exactly as `hmpzoo eval` would
(`run_protocol`: the protocol's envs, seed and duration, the run's robot and backend). The run folder gains

- `evals/<protocol>/it<NNNNNN>/result.json` (+ report.md): the full result of each evaluation;
- `eval_log.csv`: one row per evaluation, the iteration, the protocol's aggregates with their 95% CIs
  (`<metric>`, `<metric>_ci_low`, `<metric>_ci_high`) and the evaluation's wall time;
- `eval_curves.png` (redrawn by `hmpzoo train` after each chunk, `hmpzoo.train.curves.plot_eval_log`).

So "train until the fidelity metrics flatten" reads off one plot. The evaluation's wall time is not part of the
iteration's `steps_per_s`, and a chunk's `--max-minutes` is checked between iterations, so an evaluation can
run past it by its own duration.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

from hmpzoo import distributed
from hmpzoo.eval.protocol import ProtocolSpec, load_protocol
from hmpzoo.eval.results import Result
from hmpzoo.eval.runner import local_num_envs, run_protocol, write_outputs
from hmpzoo.specs.run import RunSpec
from hmpzoo.train.config import TrainEvalSpec

EVAL_LOG, EVALS_DIR = "eval_log.csv", "evals"


def load_evaluation(spec: TrainEvalSpec | None) -> ProtocolSpec | None:
    """The protocol of a spec's `evaluation:` (None for none), checked before any training: an unknown name, or
    a protocol that cannot be split over this run's ranks, stops the run before it starts, not at its first
    evaluation. Call after `distributed.init`."""
    if spec is None:
        return None
    protocol = load_protocol(spec.protocol)
    local_num_envs(protocol)
    return protocol


def eval_row(iteration: int, result: Result, wall_s: float) -> dict:
    """One `eval_log.csv` row: the iteration, each aggregate's value and CI (NaN where none), the wall time."""
    row: dict = {"iteration": iteration, "protocol": result.protocol.name}
    for a in result.aggregates:
        row[a.name] = math.nan if a.value is None else a.value
        row[f"{a.name}_ci_low"] = math.nan if a.ci_low is None else a.ci_low
        row[f"{a.name}_ci_high"] = math.nan if a.ci_high is None else a.ci_high
    row["eval_s"] = round(wall_s, 2)
    return row


def evaluate_saved_policy(run_dir: Path, policy_dir: Path, iteration: int, protocol: ProtocolSpec,
                          run: RunSpec) -> dict | None:  # fmt: skip
    """Score the checkpoint in `policy_dir` on `protocol`; rank 0 writes its result under run_dir/evals and gets
    the `eval_log.csv` row back (other ranks, which run their shards of the protocol, get None)."""
    t0 = time.monotonic()
    result = run_protocol(protocol, str(policy_dir), run)
    if not distributed.is_main():
        return None
    write_outputs(result, run_dir / EVALS_DIR / protocol.name / f"it{iteration:06d}", True, protocol.duration_s)
    return eval_row(iteration, result, time.monotonic() - t0)
