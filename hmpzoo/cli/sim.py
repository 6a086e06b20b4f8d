"""`hmpzoo sim ...`: batched simulation commands."""

from __future__ import annotations

import json
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from hmpzoo.cli.errors import UserError

app = typer.Typer(help="Batched G1 simulation (mujoco | warp).", no_args_is_help=True)


@app.command("bench")
def bench_cmd(
    backend: Annotated[str, typer.Option("--backend", "-b", help="mujoco | warp")] = "mujoco",
    num_envs: Annotated[int, typer.Option("--num-envs", "-n", min=1, help="worlds stepped together")] = 64,
    steps: Annotated[int, typer.Option("--steps", "-s", min=1, help="control steps a variant and round")] = 100,
    device: Annotated[
        str | None, typer.Option("--device", "-d", help="cpu | cuda[:i] (default: cuda for warp if present)")
    ] = None,
    threads: Annotated[int, typer.Option("--threads", "-t", min=0, help="mujoco worker threads (0: a core each)")] = 0,
    rounds: Annotated[int, typer.Option("--rounds", min=1, help="alternating rounds; medians reported")] = 3,
    torch_threads: Annotated[
        int | None, typer.Option("--torch-threads", min=1, help="torch intra-op threads (mujoco default 1)")
    ] = None,
    as_json: Annotated[bool, typer.Option("--json", help="print the result as JSON")] = False,
) -> None:
    """Control steps per second of the full step (physics + p_t + history) and of the raw physics."""
    from hmpzoo.sim.bench import run_bench

    if backend not in ("mujoco", "warp"):
        raise UserError(f"--backend must be mujoco or warp, not {backend!r}")
    if backend == "mujoco" and device not in (None, "cpu"):
        raise UserError(f"the mujoco backend runs on the CPU, not {device!r}; use --backend warp")
    if backend == "warp" and device and device.startswith("cuda"):
        import torch

        if not torch.cuda.is_available():
            raise UserError(f"--device {device}: no CUDA device here; use --device cpu (slow) or a GPU machine")
    console = Console(stderr=True)
    if backend == "warp":
        console.print("warp: the first run compiles kernels (about 15 s on CPU, 90 s on a GPU)")
    res = run_bench(backend, num_envs, steps, device, threads, rounds, torch_threads=torch_threads)
    if as_json:
        print(json.dumps(res.to_dict(), indent=2))
        return
    table = Table(title=f"hmpzoo sim bench: {backend} on {res.device}, {num_envs} envs")
    table.add_column("variant")
    table.add_column("control steps/s", justify="right")
    table.add_column("physics steps/s", justify="right")
    rows = [("full (physics + p_t + history)", res.full), ("raw physics", res.raw)]
    if res.raw_single is not None:
        rows += [("raw physics, 1 thread", res.raw_single), (f"raw 1 thread x {res.threads}", res.reference)]
    for name, rate in rows:
        table.add_row(name, f"{rate:,.0f}", f"{rate * res.substeps:,.0f}")
    Console().print(table)
    m = res.machine
    what = m.get("gpu") or m["cpu"]
    ref = "raw 1 thread x threads" if res.raw_single is not None else "raw"
    print(
        f"full / {ref}: {res.full_vs_reference:.0%}, full / raw: {res.full_vs_raw:.0%}   "
        f"({what}, {m['cores']} cores, threads {res.threads}, torch threads {res.torch_threads})"
    )
