"""`hmpzoo`: the command-line entry point. Each command group lives in its own module."""

from __future__ import annotations

import sys

import typer

from hmpzoo.cli import assets, deploy, eval, leaderboard, motion, sim, spec, train, zoo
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
app.add_typer(motion.app, name="motion")
app.command("train")(train.train_cmd)
app.add_typer(eval.app, name="eval")
app.add_typer(zoo.app, name="zoo")
app.add_typer(leaderboard.app, name="leaderboard")
app.command("submit")(leaderboard.submit_cmd)
app.add_typer(deploy.app, name="deploy")


def main(argv: list[str] | None = None) -> None:
    sys.exit(run_guarded(app, _default_subcommand(sys.argv[1:] if argv is None else argv)))


def _default_subcommand(argv: list[str]) -> list[str]:
    """`hmpzoo eval SPEC ...` is short for `hmpzoo eval run SPEC ...`."""
    if len(argv) >= 2 and argv[0] == "eval" and argv[1] not in ("run", "compare") and not argv[1].startswith("-"):
        return ["eval", "run", *argv[1:]]
    return argv


__all__ = ["UserError", "app", "main"]
