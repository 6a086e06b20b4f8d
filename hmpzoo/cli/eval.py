"""`hmpzoo eval SPEC` (run protocols on policies) and `hmpzoo eval compare A B`.

Under `torchrun --nproc-per-node N -m hmpzoo eval SPEC` each protocol runs in N shards of `num_envs / N`
envs, seeds `seed + rank` (`hmpzoo.eval.runner`); rank 0 prints and writes the results.
"""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console

from hmpzoo.cli.eval_compare import compare_cmd

app = typer.Typer(help="Evaluate policies on protocols; compare results.", no_args_is_help=True)
app.command("compare")(compare_cmd)


@app.command("run")
def run_cmd(
    spec_file: Path = typer.Argument(..., help="an eval spec (specs/eval/*.yaml)"),
    set_: list[str] = typer.Option([], "--set", help="override: dotted.key=value (repeatable)"),
    out: Path = typer.Option(None, "--out", help="output folder (default: the spec's out_dir/name)"),
    report: bool = typer.Option(None, "--report/--no-report", help="write report.md and plots"),
) -> None:
    """Run every protocol of the spec on every policy; print a table, write result.json (+ report) each."""
    from hmpzoo import distributed
    from hmpzoo.eval.config import EvalSpec
    from hmpzoo.eval.policies import load_policy
    from hmpzoo.eval.protocol import load_protocol
    from hmpzoo.eval.report import result_table
    from hmpzoo.eval.runner import run_protocol, slug, write_outputs
    from hmpzoo.specs.loader import load_spec

    spec = load_spec(EvalSpec, spec_file, set_)
    # everything is resolved (protocols, checkpoints) before anything runs or is written
    protocols = [load_protocol(p) for p in spec.protocols]
    device = distributed.rank_device(spec.sim)  # the CPU for mujoco; cuda:LOCAL_RANK under torchrun
    policies = {ref: load_policy(ref, device) for ref in spec.policies}
    root = out or spec.out_dir / spec.name
    with distributed.session(device) as ranks:
        console = Console(quiet=not ranks.is_main)
        on = f", {ranks.world_size} ranks" if ranks.world_size > 1 else ""
        for protocol in protocols:
            for ref in spec.policies:
                console.print(f"[bold]{protocol.name}[/] v{protocol.version} · {ref} · {spec.sim.backend} "
                              f"({protocol.num_envs} envs x {protocol.duration_s:g} s{on})")  # fmt: skip
                result = run_protocol(protocol, policies[ref], spec)
                if not ranks.is_main:
                    continue
                path = write_outputs(result, root / protocol.name / slug(ref),
                                     spec.report if report is None else report, protocol.duration_s)  # fmt: skip
                console.print(result_table(result))
                console.print(f"[green]wrote[/] {path}  ({result.provenance.wall_time_s:.1f} s)")
