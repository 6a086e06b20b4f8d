"""`hmpzoo submit` and `hmpzoo leaderboard show | verify | render | check`."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from hmpzoo.cli.errors import UserError, register

register("hmpzoo.zoo.manifest:ZooError", "hmpzoo.eval.results:ResultError")

app = typer.Typer(help="Leaderboards: ranked results with confidence intervals, re-verifiable.", no_args_is_help=True)

OFFLINE = typer.Option(False, "--offline", help="use only the Hugging Face cache (also: HF_HUB_OFFLINE=1)")
ENDPOINT = typer.Option(None, "--endpoint", help="Hub endpoint or mirror URL")


def submit_cmd(
    result: Path = typer.Argument(..., help="result.json written by `hmpzoo eval`"),
    leaderboard: str = typer.Option(..., "--leaderboard", help="board name (a folder of leaderboards/)"),
    submitter: str = typer.Option(..., "--submitter", help="your name or handle"),
    policy: str = typer.Option(..., "--policy", help="zoo id or hf://org/repo@<commit>/path of the policy"),
    hmp: str = typer.Option(None, "--hmp", help="zoo id or hf:// reference of the HMP the policy drives"),
    entry_id: str = typer.Option(None, "--id", help="entry id (default: submitter-label-weights hash)"),
    notes: str = typer.Option("", "--notes", help="free text shown with the entry"),
    offline: bool = OFFLINE,
    endpoint: str = ENDPOINT,
) -> None:
    """Validate a result as a leaderboard entry and write leaderboards/NAME/entries/ID.json (open a PR with it)."""
    from hmpzoo.leaderboard.board import submit
    from hmpzoo.leaderboard.render import render_all

    path, warnings = submit(
        result, leaderboard, submitter, policy, hmp, entry_id=entry_id, notes=notes, offline=offline, endpoint=endpoint
    )
    console = Console(stderr=True)
    for w in warnings:
        console.print(f"[yellow]warning[/] {w}")
    render_all()
    console.print(f"[green]wrote[/] {path} (README regenerated); commit both and open a pull request")
    print(path)


@app.command("show")
def show_cmd(name: str = typer.Argument(..., help="board name")) -> None:
    """Rank a board's entries (overlapping 95% CIs share a rank); ✓ marks re-verified entries."""
    from hmpzoo.leaderboard.board import open_board
    from hmpzoo.leaderboard.ranking import rank_entries
    from hmpzoo.leaderboard.render import cell

    b = open_board(name)
    ranked = rank_entries(b.entries, b.spec.primary)
    cols = [b.spec.primary, *[c for c in b.spec.columns if c != b.spec.primary]]
    table = Table("rank", "entry", "submitter", *cols, "verified", title=f"{name} (ranked on {b.spec.primary})")
    for r in ranked:
        vals = []
        for c in cols:
            try:
                vals.append(cell(r, r.entry.result.aggregate(c)))
            except KeyError:
                vals.append("—")
        table.add_row(str(r.rank or "—"), r.entry.id, r.entry.submitter, *vals, "✓" if r.verified else "")
    console = Console()
    if not ranked:
        console.print(f"{name}: no entries yet")
        return
    console.print(table)


@app.command("verify")
def verify_cmd(
    entry: Path = typer.Argument(..., help="entry file, leaderboards/NAME/entries/ID.json"),
    backend: str = typer.Option(None, "--backend", help="mujoco | warp (default: the entry's)"),
    offline: bool = OFFLINE,
    endpoint: str = ENDPOINT,
) -> None:
    """Re-run the entry's protocol on its checkpoints; on agreement, mark it verified and re-render."""
    from hmpzoo.leaderboard.render import render_all
    from hmpzoo.leaderboard.verify import verify

    v = verify(entry, backend=backend, offline=offline, endpoint=endpoint)
    render_all()
    Console(stderr=True).print(
        f"[green]verified[/] {entry}: {len(v.metrics)} aggregates agree ({v.backend}, {v.device})"
    )


@app.command("render")
def render_cmd() -> None:
    """Regenerate every board's README.md and the index."""
    from hmpzoo.leaderboard.render import render_all

    for p in render_all():
        print(p)


@app.command("check")
def check_cmd() -> None:
    """Validate every committed board and entry, and that the READMEs are current (CI runs this)."""
    from hmpzoo.leaderboard.board import check_all, leaderboards_dir

    n, errors, warnings = check_all()
    console = Console(stderr=True)
    for w in warnings:
        console.print(f"[yellow]warning[/] {w}")
    for e in errors:
        console.print(f"[red]error[/] {e}")
    if errors:
        raise UserError(f"{len(errors)} problem(s) in {leaderboards_dir()}")
    console.print(f"[green]ok[/] {n} entries in {leaderboards_dir()}")
