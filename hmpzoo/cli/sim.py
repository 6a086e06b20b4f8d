"""`hmpzoo sim ...`: batched simulation commands."""

from __future__ import annotations

import typer

app = typer.Typer(help="Batched G1 simulation (mujoco | warp).", no_args_is_help=True)
