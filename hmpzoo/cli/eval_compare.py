"""`hmpzoo eval compare A B`: two results of one protocol side by side, with paired tests where rows pair."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from hmpzoo.cli.errors import register

register("hmpzoo.eval.results:ResultError")


def compare_cmd(
    a: Path = typer.Argument(..., help="baseline result.json (or its folder)"),
    b: Path = typer.Argument(..., help="result.json to compare against the baseline"),
) -> None:
    """Compare two results: values, 95% CIs, the difference b − a with its CI and a p-value.

    Rows pair up by the protocol's episode key (e.g. env index under the same
    seed): then a paired bootstrap CI and a Wilcoxon signed-rank p-value; else
    an unpaired bootstrap CI and Welch's t-test.
    """
    from hmpzoo.eval.report import comparison_table
    from hmpzoo.eval.results import ResultError, compare_results, read_result

    ra, rb = read_result(a), read_result(b)
    comparisons, warnings = compare_results(ra, rb)
    console = Console()
    for w in warnings:
        console.print(f"[yellow]warning:[/] {w}")
    if not comparisons:
        raise ResultError(f"{a} and {b} share no metric")
    label_a, label_b = ra.label, rb.label
    if label_a == label_b:
        label_a, label_b = f"a: {label_a}", f"b: {label_b}"
    console.print(comparison_table(comparisons, label_a, label_b))
