"""`hmpzoo train SPEC`: train what a train spec declares, resumable.

Under `torchrun --nproc-per-node N -m hmpzoo train SPEC` the N ranks share the run (`hmpzoo.distributed`):
each steps `sim.num_envs / N` envs on its own device; rank 0 logs and writes the run folder.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console


def train_cmd(
    spec_file: Path = typer.Argument(..., help="a train or distill spec (specs/train/*.yaml)"),
    set_: list[str] = typer.Option([], "--set", help="override: dotted.key=value (repeatable)"),
    resume: bool = typer.Option(False, "--resume", help="continue from the run folder's training state"),
    max_minutes: float = typer.Option(None, "--max-minutes", help="stop (and save) after this much wall time"),
    iterations: int = typer.Option(None, "--iterations", help="train at most this many iterations now"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Train a policy from a spec; the run folder holds the training state, a CSV log and the spec."""
    from hmpzoo import distributed
    from hmpzoo.specs.loader import load_spec, read_spec
    from hmpzoo.train.curves import CURVES_FILE, EVAL_CURVES_FILE, plot_eval_log
    from hmpzoo.train.evaluation import EVAL_LOG, last_evaluation

    kind = read_spec(spec_file, set_)[0].get("kind", "train")
    if kind == "distill":  # phase 2: the HMP distilled from an expert
        from hmpzoo.train.curves import plot_distill_log as plot
        from hmpzoo.train.distill import LOG_FILE
        from hmpzoo.train.distill import distill as run
        from hmpzoo.train.distill_config import DistillSpec as kind_spec
    else:
        from hmpzoo.train.config import TrainSpec as kind_spec
        from hmpzoo.train.curves import plot_training_log as plot
        from hmpzoo.train.ppo import LOG_FILE
        from hmpzoo.train.ppo import train as run

    spec = load_spec(kind_spec, spec_file, set_)
    with distributed.session(distributed.rank_device(spec.sim)) as ranks:
        s = run(spec, resume=resume, max_minutes=max_minutes, iterations=iterations, quiet=quiet)
    if ranks.is_main:
        on = f" on {ranks.world_size} ranks" if ranks.world_size > 1 else ""
        Console(stderr=True).print(
            f"[green]ok[/] {s.run_dir}: iterations {s.first_iteration} -> {s.last_iteration} "
            f"in {s.wall_s:.0f} s ({s.steps_per_s:,.0f} env steps/s{on})"
        )
        if (s.run_dir / LOG_FILE).is_file():  # a chunk that ran no iteration wrote no log
            Console(stderr=True).print(f"curves: {plot(s.run_dir / LOG_FILE, s.run_dir / CURVES_FILE)}")
        if (s.run_dir / EVAL_LOG).is_file():  # `evaluation:` in the spec
            png = plot_eval_log(s.run_dir / EVAL_LOG, s.run_dir / EVAL_CURVES_FILE)
            Console(stderr=True).print(f"evaluations: {png} (last: {last_evaluation(s.run_dir / EVAL_LOG)})")
        if s.warmup_steps:
            Console(stderr=True).print(f"resumed after a warm-up of {s.warmup_steps} env steps (no learning)")
        if s.not_restored:
            Console(stderr=True).print(f"[yellow]note[/] the resumed state held no {', '.join(s.not_restored)} "
                                       "state (written before it was saved): that part started fresh")  # fmt: skip
