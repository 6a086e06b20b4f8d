"""`hmpzoo`: the command-line entry point. Each command group lives in its own module."""

from __future__ import annotations

import sys

import typer

from hmpzoo.cli import assets, sim, spec, train
from hmpzoo.cli.errors import UserError, run_guarded

app = typer.Typer(
    name="hmpzoo",
    help="Hybrid motion priors for humanoid locomotion: specs, training, evaluation, model zoo.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(spec.app, name="spec")
app.add_typer(assets.app, name="assets")
app.add_typer(sim.app, name="sim")
app.command("train")(train.train_cmd)


def main() -> None:
    sys.exit(run_guarded(app))


__all__ = ["UserError", "app", "main"]
