"""`hmpzoo motion convert|info|fetch`: motion sets and clip files for the G1."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from hmpzoo.cli.errors import UserError, register

if TYPE_CHECKING:  # mujoco and the motion pipeline load when a command runs, not for `hmpzoo --help`
    from hmpzoo.assets.config import RobotSpec
    from hmpzoo.assets.robot import Robot
    from hmpzoo.motion.sources import MotionSet

register("hmpzoo.motion.clip:MotionError")
app = typer.Typer(help="Motion sets: convert clips to 50 Hz, show what a set holds, fetch it ahead.",
                  no_args_is_help=True)  # fmt: skip
_SPEC_EXT = (".yaml", ".yml")


def _robot(spec: RobotSpec | None = None) -> Robot:
    """The G1 (the default robot spec, or a run's) that clips are converted and checked against."""
    from hmpzoo.assets.config import RobotSpec
    from hmpzoo.assets.robot import Robot
    from hmpzoo.sim.config import SimSpec

    return Robot.build(spec or RobotSpec(), SimSpec())


def _load(spec_path: Path, overrides: list[str], console: Console, robot: Robot) -> MotionSet:
    from hmpzoo.motion.sources import load_motion_set, load_motion_set_spec

    spec = load_motion_set_spec(spec_path, overrides)
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        console=console, transient=True,
    ) as bar:  # fmt: skip
        task = bar.add_task(f"loading {spec.name}", total=None)

        def on_clip(k: int, n: int, name: str) -> None:
            bar.update(task, total=n, completed=k, description=f"{spec.name}: {name}")

        ms = load_motion_set(spec, robot, quiet=False, on_clip=on_clip)
        bar.update(task, completed=len(ms.clips))
    return ms


def _out_file(out: Path, name: str) -> Path:
    if out.suffix == ".npz" and not out.is_dir():
        return out
    return out / f"{name.replace('/', '__')}.npz"


@app.command("convert")
def convert_cmd(
    source: Path = typer.Argument(..., help="a motion-set spec (.yaml), a LaFAN1 CSV or an npz clip"),
    out: Path = typer.Option(..., "-o", "--out", help="output folder (or .npz file for a single clip)"),
    fps: float = typer.Option(50.0, "--fps", help="target rate (single files; a spec says its own)"),
    csv_fps: float = typer.Option(30.0, "--csv-fps", help="frame rate of a CSV file"),
    layout: str = typer.Option("auto", "--layout", help="npz layout: auto | mjlab | minimal"),
    set_: list[str] = typer.Option([], "--set", help="spec override: dotted.key=value (repeatable)"),
) -> None:
    """Convert clips to the robot's full state at 50 Hz (lerp/slerp, MuJoCo FK, finite differences)."""
    from hmpzoo.motion import convert, formats

    console = Console(stderr=True)
    robot = _robot()
    if source.suffix in _SPEC_EXT:
        clips = _load(source, set_, console, robot).clips
    elif source.suffix == ".csv":
        clips = [convert.to_clip(formats.read_lafan1_csv(source, csv_fps), robot, fps=fps,
                                 source=f"lafan1_csv:{source}")]  # fmt: skip
    elif source.suffix == ".npz":
        if layout not in ("auto", "mjlab", "minimal"):
            raise UserError(f"--layout {layout}: expected auto, mjlab or minimal")
        found, arrays = formats.read_npz(source, layout)  # type: ignore[arg-type]
        name, src = source.stem, f"npz:{source}"
        if found == "minimal":
            clip = convert.to_clip(formats.minimal_to_trajectory(name, arrays), robot, fps=fps, source=src)
        else:
            clip = convert.from_mjlab_arrays(
                name, arrays, robot, fps=fps, source=src,
                body_names=arrays.get("body_names"), joint_names=arrays.get("joint_names"),
            )  # fmt: skip
        clips = [clip]
    else:
        raise UserError(f"{source}: expected a .yaml spec, a .csv or an .npz file")
    if len(clips) > 1 and out.suffix == ".npz":
        raise UserError(f"-o {out}: {len(clips)} clips need an output folder, not a file")
    for c in clips:
        path = c.save(_out_file(out, c.name))
        label = " [bold yellow](synthetic)[/]" if c.synthetic else ""
        console.print(f"[green]ok[/] {path}  {c.num_frames} frames at {c.fps:g} Hz{label}")


def info_table(ms: MotionSet) -> Table:
    """Per clip: frames, duration, mean/max planar base speed, weight and sampling share; totals last."""
    import numpy as np

    spec = ms.spec
    syn = " — SYNTHETIC (not motion capture)" if ms.synthetic else ""
    t = Table(title=f"motion set {spec.name}: {len(ms.clips)} clips at {spec.fps:g} Hz{syn}",
              caption=spec.note or None)  # fmt: skip
    t.add_column("clip", no_wrap=True)
    t.add_column("source", no_wrap=True)
    for col in ("frames", "dur s", "v̄ m/s", "v max", "weight", "share %"):
        t.add_column(col, justify="right", no_wrap=True)
    frames = np.array([c.num_frames for c in ms.clips], dtype=float)
    w = np.array(ms.weights) * (frames if spec.sample_by == "duration" else 1.0)
    share = 100.0 * w / w.sum()
    speeds = [c.base_speed for c in ms.clips]
    for c, sp, wt, sh in zip(ms.clips, speeds, ms.weights, share, strict=True):
        src = spec.sources[ms.source_index[ms.clips.index(c)]].type
        t.add_row(c.name, src, f"{c.num_frames}", f"{c.duration_s:.2f}", f"{sp.mean():.2f}",
                  f"{sp.max():.2f}", f"{wt:g}", f"{sh:.1f}")  # fmt: skip
    allsp = np.concatenate(speeds)
    total_s = sum(c.duration_s for c in ms.clips)
    t.add_section()
    t.add_row(f"total ({len(ms.clips)} clips)", "", f"{int(frames.sum())}", f"{total_s:.1f}",
              f"{allsp.mean():.2f}", f"{allsp.max():.2f}", "", "100.0", style="bold")  # fmt: skip
    return t


@app.command("info")
def info_cmd(
    spec: Path = typer.Argument(..., help="a motion-set spec (.yaml)"),
    set_: list[str] = typer.Option([], "--set", help="spec override: dotted.key=value (repeatable)"),
) -> None:
    """Per-clip duration, frames and base speeds of a motion set (fetching and converting if needed)."""
    console = Console()
    ms = _load(spec, set_, Console(stderr=True), _robot())
    console.print(info_table(ms))
    total = sum(c.duration_s for c in ms.clips)
    console.print(f"total duration {total:.1f} s ({total / 60:.1f} min); v̄/v max: planar pelvis speed over frames")


@app.command("fetch")
def fetch_cmd(
    spec: Path = typer.Argument(..., help="a motion-set spec (.yaml)"),
    set_: list[str] = typer.Option([], "--set", help="spec override: dotted.key=value (repeatable)"),
) -> None:
    """Download a motion set's files and convert them into the cache ahead of training."""
    from hmpzoo.motion.sources import motion_cache_dir

    console = Console(stderr=True)
    robot = _robot()
    ms = _load(spec, set_, console, robot)
    console.print(f"[green]ok[/] {len(ms.clips)} clips of {ms.spec.name} in {motion_cache_dir(robot)}")


@app.command("sampling")
def sampling_cmd(
    run_dir: Path = typer.Argument(..., help="an expert training run folder (spec.json + training state)"),
    top: int = typer.Option(10, "--top", min=1, help="bins to list, most-drawn first"),
    json_: bool = typer.Option(False, "--json", help="every bin and clip as JSON on stdout"),
) -> None:
    """Where a tracking run's adaptive sampler sends the episode starts, and the failure rates behind it."""
    import json
    import math

    from safetensors.torch import load_file

    from hmpzoo.motion.library import MotionLibrary
    from hmpzoo.train.config import TrainSpec
    from hmpzoo.train.state import STATE_FILE

    if not (run_dir / "spec.json").is_file() or not (run_dir / STATE_FILE).is_file():
        raise UserError(f"{run_dir}: not a training run folder (needs spec.json and {STATE_FILE})")
    spec = TrainSpec.model_validate_json((run_dir / "spec.json").read_text())
    if spec.task.name != "tracking":
        raise UserError(f"{run_dir}: a {spec.task.name} run; start sampling is the tracking task's")
    prefix = "env.task."  # the tracking task's state (`TrackingTask.state_dict`) under the training state's env part
    saved = {k[len(prefix) :]: v for k, v in load_file(str(run_dir / STATE_FILE)).items() if k.startswith(prefix)}
    lib = MotionLibrary.from_spec(spec.task.motions, _robot(spec.robot), sampling=spec.task.sampling)
    sampler = lib.sampler
    try:
        sampler.load_state_dict(saved)
    except ValueError as e:
        raise UserError(f"{run_dir}: its sampler statistics do not fit {spec.task.motions}: {e}") from None
    bins, clips = sampler.report(lib.clip_names, lib.fps)
    if json_:
        typer.echo(json.dumps({"run": str(run_dir), "bins": bins, "clips": clips}, indent=1))
        return
    console = Console()
    fmt = lambda x: "—" if math.isnan(x) else f"{x:.2f}"  # noqa: E731
    t = Table(title=f"{run_dir}: the {top} bins that draw the most starts (of {len(bins)})")
    t.add_column("clip", overflow="fold")  # whole names, folded in a narrow terminal
    for col in ("time (s)", "failures / 1,000 env-steps", "starts now", "starts at base"):
        t.add_column(col, justify="right")
    for r in sorted(bins, key=lambda r: -r["start_share"])[:top]:
        t.add_row(r["clip"], f"{r['start_s']:.1f}–{r['end_s']:.1f}", fmt(r["failures_per_1000_steps"]),
                  f"{100 * r['start_share']:.1f}%", f"{100 * r['base_share']:.1f}%")  # fmt: skip
    console.print(t)
    c = Table(title="per clip")
    c.add_column("clip", overflow="fold")
    for col in ("starts now", "starts at base", "highest bin failures / 1,000 env-steps"):
        c.add_column(col, justify="right")
    for r in sorted(clips, key=lambda r: -r["start_share"]):
        c.add_row(r["clip"], f"{100 * r['start_share']:.1f}%", f"{100 * r['base_share']:.1f}%",
                  fmt(r["max_failures_per_1000_steps"]))  # fmt: skip
    console.print(c)


__all__ = ["app", "info_table"]
