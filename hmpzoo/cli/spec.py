"""`hmpzoo spec validate FILE` and `hmpzoo spec schema`."""

from __future__ import annotations

import json
from pathlib import Path

import typer
from rich.console import Console

from hmpzoo.cli.errors import UserError
from hmpzoo.specs.kinds import SPEC_KINDS, load_any, spec_class

app = typer.Typer(help="Validate specs and print their JSON Schema.", no_args_is_help=True)


@app.command("validate")
def validate_cmd(
    files: list[Path] = typer.Argument(..., help="YAML spec files"),
    set_: list[str] = typer.Option([], "--set", help="override: dotted.key=value (repeatable)"),
    show: bool = typer.Option(False, "--show", help="print the resolved spec as JSON"),
) -> None:
    """Check spec files (with their `extends:` chain and overrides); print the resolved spec with --show."""
    console = Console()
    for f in files:
        spec = load_any(f, set_)
        console.print(f"[green]ok[/] {f} ({type(spec).__name__})")
        if show:
            print(spec.model_dump_json(indent=2))


@app.command("schema")
def schema_cmd(kind: str = typer.Option("run", "--kind", help=f"one of: {', '.join(SPEC_KINDS)}")) -> None:
    """Print the JSON Schema of a spec kind (for editors and validators)."""
    if kind not in SPEC_KINDS:
        raise UserError(f"unknown spec kind {kind!r} (expected one of: {', '.join(SPEC_KINDS)})")
    print(json.dumps(spec_class(kind).model_json_schema(), indent=2))
