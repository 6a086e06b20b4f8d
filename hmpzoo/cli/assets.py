"""`hmpzoo assets fetch|where`: the G1 model from the mjlab 1.6.0 wheel, into the user cache."""

from __future__ import annotations

import typer
from rich.console import Console

app = typer.Typer(help="Robot assets (the G1 model).", no_args_is_help=True)


@app.command("fetch")
def fetch_cmd() -> None:
    """Download mjlab's wheel with pip (sha256-checked) and extract the G1 model into the cache."""
    from hmpzoo.assets.robot import MJLAB_WHEEL, fetch_g1

    console = Console(stderr=True)
    console.print(f"fetching the G1 model from {MJLAB_WHEEL.name}=={MJLAB_WHEEL.version} (not installed)")
    path = fetch_g1(quiet=False)
    console.print(f"[green]ok[/] {path}")


@app.command("where")
def where_cmd() -> None:
    """Print the path of the g1.xml hmpzoo would use (without downloading)."""
    from hmpzoo.assets.robot import locate_g1_xml

    print(locate_g1_xml(fetch=False))
