"""Reports of results: rich tables, Markdown tables, PNG plots (matplotlib, Agg backend).

Each plot is a function of arrays that writes one PNG. `write_report` draws
the plots a result's tables allow, by these table and column names (the
protocol runners write them):

    segments: cmd_vx_mps cmd_vy_mps cmd_wz_radps vx_mps vy_mps wz_radps   -> velocity_command_vs_achieved.png
    speed:    v_target_mps v_mean_mps                                     -> speed_progression.png
    falls:    env t_fall_s t_upright_s                                    -> recovery_timeline.png
    stages:   stage perplexity                                            -> stage_perplexity.png

and always `report.md`: the aggregates, a per-clip table where the episodes table has
`start_clip terminated_clip body_pos_error_mm` (tracking_fidelity), and the provenance.
"""

from __future__ import annotations

import io
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rich.table import Table as RichTable  # noqa: E402

from hmpzoo.eval.results import Aggregate, Comparison, Result  # noqa: E402
from hmpzoo.utils.files import atomic_write_bytes  # noqa: E402

_ARROW = {"lower": "↓", "higher": "↑", "none": ""}


def fmt(x: float | None, digits: int = 3) -> str:
    """A number with `digits` significant digits, '—' for missing."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if x == 0:
        return "0"
    mag = math.floor(math.log10(abs(x)))
    if mag >= 5 or mag < -3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{max(digits - 1 - mag, 0)}f}"


def _ci(a: Aggregate) -> str:
    return "" if a.ci_low is None else f"[{fmt(a.ci_low)}, {fmt(a.ci_high)}]"


def _std(a: Aggregate) -> str:
    return "" if a.std is None or a.stat != "mean" else f"± {fmt(a.std)}"


# --------------------------------------------------------------------------- tables


def result_table(result: Result) -> RichTable:
    """The aggregates of a result as a rich table (value, ± std over rows, 95% CI, n)."""
    p = result.protocol
    t = RichTable(
        title=f"{result.label} — {p.name} v{p.version} ({p.sha256[:12]})",
        caption=f"dataset: {result.provenance.dataset}; backend: {result.provenance.backend}",
    )
    for name, just in (("metric", "left"), ("value", "right"), ("± std", "right"), ("95% CI", "right")):
        t.add_column(name, justify=just)
    t.add_column("unit")
    t.add_column("n", justify="right")
    for a in result.aggregates:
        t.add_row(f"{a.name} {_ARROW[a.direction]}", fmt(a.value), _std(a), _ci(a), a.unit, str(a.n))
    return t


def markdown_table(result: Result) -> str:
    """The aggregates of a result as a Markdown table."""
    lines = [
        "| metric | value | ± std | 95% CI | unit | n | better |",
        "|---|---:|---:|---:|---|---:|---|",
    ]
    for a in result.aggregates:
        better = {"lower": "lower", "higher": "higher", "none": ""}[a.direction]
        lines.append(f"| {a.name} | {fmt(a.value)} | {_std(a)} | {_ci(a)} | {a.unit} | {a.n} | {better} |")
    return "\n".join(lines) + "\n"


def comparison_table(comparisons: Sequence[Comparison], label_a: str, label_b: str) -> RichTable:
    """Two results side by side: values with CIs, the difference b - a with its CI, p-value, verdict."""
    t = RichTable(
        title=f"{label_b} vs {label_a}",
        caption="Δ CI: bootstrap of the difference, paired where rows pair by episode key; "
        "p: Wilcoxon signed-rank (paired), Welch t (unpaired), bootstrap (ratios)",
    )
    for name, just in (
        ("metric", "left"),
        (label_a, "right"),
        (label_b, "right"),
        ("Δ (b − a) [95% CI]", "right"),
        ("p", "right"),
        ("", "left"),
    ):
        t.add_column(name, justify=just)
    colors = {"better": "green", "worse": "red"}
    for c in comparisons:
        tt = c.test
        delta = "—" if tt is None else f"{fmt(tt.estimate)} [{fmt(tt.ci_low)}, {fmt(tt.ci_high)}]"
        p = "—" if tt is None else f"{fmt(tt.p_value, 2)} ({'paired' if c.paired else 'unpaired'})"
        v = c.verdict
        t.add_row(
            f"{c.name} ({c.unit}) {_ARROW[c.direction]}",
            f"{fmt(c.a.value)} {_ci(c.a)}",
            f"{fmt(c.b.value)} {_ci(c.b)}",
            delta,
            p,
            f"[{colors[v]}]{v}[/]" if v in colors else v,
        )
    return t


def per_clip_table(result: Result) -> str:
    """Per clip of a tracking result: rollouts started on it, their mean body position error, and the
    first terminations that happened on it (a rollout moves on to a new clip when one ends). Markdown."""
    rows = result.tables["episodes"].rows
    clips = sorted({r["start_clip"] for r in rows} | {r["terminated_clip"] for r in rows} - {""})
    lines = [
        "| clip | rollouts started | body position error (mm) of those | first terminations on it |",
        "|---|---:|---:|---:|",
    ]
    for c in clips:
        errs = [r["body_pos_error_mm"] for r in rows if r["start_clip"] == c and r["body_pos_error_mm"] is not None]
        ended = sum(r["terminated_clip"] == c for r in rows)
        lines.append(f"| {c} | {len(errs)} | {fmt(float(np.mean(errs))) if errs else '—'} | {ended} |")
    return "\n".join(lines) + "\n"


def markdown_report(result: Result) -> str:
    """A Markdown page: title, aggregates table, the per-clip table of a tracking result, protocol and
    provenance."""
    p, prov = result.protocol, result.provenance
    lines = [f"# {result.label}: {p.name}", "", markdown_table(result)]
    if _has(result, "episodes", ("start_clip", "terminated_clip", "body_pos_error_mm")):
        lines += ["## Per clip", "", per_clip_table(result)]
    lines += [
        "## Protocol",
        "",
        f"- {p.name} version {p.version}, sha256 `{p.sha256}`",
        "",
        "## Provenance",
        "",
        f"- dataset: {prov.dataset}",
        f"- hmpzoo {prov.hmpzoo_version}, commit {prov.git_commit or 'unknown'}"
        + (" (uncommitted changes)" if prov.git_dirty else ""),
        f"- backend {prov.backend} on {prov.device}; seeds {', '.join(map(str, prov.seeds))};"
        f" wall time {fmt(prov.wall_time_s)} s",
        "- versions: " + ", ".join(f"{k} {v}" for k, v in sorted(prov.versions.items())),
    ]
    lines += [f"- checkpoint {k}: sha256 `{v}`" for k, v in sorted(prov.checkpoints.items())]
    if result.notes:
        lines += ["", result.notes]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- files


def save_figure(fig, path: str | Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return atomic_write_bytes(Path(path), buf.getvalue())


# --------------------------------------------------------------------------- plots


_AXES = (("vx", "m/s"), ("vy", "m/s"), ("ωz", "rad/s"))


def plot_velocity_tracking(command, achieved, dt_s: float, path: str | Path, title: str = "") -> Path:
    """Commanded and achieved velocity of one rollout over time.

    command, achieved: (T, 3) [vx, vy, wz] base frame, m/s and rad/s; dt_s: control step.
    """
    c, a = np.asarray(command, dtype=float), np.asarray(achieved, dtype=float)
    t = np.arange(c.shape[0]) * dt_s
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(t, c[:, i], "k--", lw=1.2, label="command")
        ax.plot(t, a[:, i], lw=1.0, label="achieved")
        ax.set_ylabel(f"{_AXES[i][0]} [{_AXES[i][1]}]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(title or "velocity command vs achieved")
    return save_figure(fig, path)


def plot_command_vs_achieved(command, achieved, path: str | Path, title: str = "") -> Path:
    """Achieved against commanded velocity, one point per command segment, per axis.

    command, achieved: (S, 3) [vx, vy, wz] (segment means), m/s and rad/s.
    """
    c, a = np.asarray(command, dtype=float), np.asarray(achieved, dtype=float)
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for i, ax in enumerate(axes):
        ax.scatter(c[:, i], a[:, i], s=6, alpha=0.5)
        finite = np.isfinite(c[:, i])
        lo, hi = (np.nanmin(c[finite, i]), np.nanmax(c[finite, i])) if finite.any() else (-1.0, 1.0)
        ax.plot([lo, hi], [lo, hi], "k--", lw=1)
        ax.set_xlabel(f"commanded {_AXES[i][0]} [{_AXES[i][1]}]")
        ax.set_ylabel(f"achieved {_AXES[i][0]} [{_AXES[i][1]}]")
        ax.grid(alpha=0.3)
    fig.suptitle(title or "velocity command vs achieved")
    return save_figure(fig, path)


def plot_speed_progression(
    curves: Mapping[str, tuple[Sequence[float], Sequence[float], Sequence[float] | None]],
    path: str | Path,
    title: str = "",
) -> Path:
    """Achieved forward speed against commanded speed, one curve per policy (e.g. per active depth).

    curves: label -> (v_target (S,), v_mean (S,), v_std (S,) or None), m/s.
    """
    fig, ax = plt.subplots(figsize=(6, 5))
    vmax = 0.0
    for label, (vt, vm, vs) in curves.items():
        vt, vm = np.asarray(vt, dtype=float), np.asarray(vm, dtype=float)
        vmax = max(vmax, float(np.nanmax(vt)) if vt.size else 0.0)
        ax.plot(vt, vm, "o-", label=label)
        if vs is not None:
            s = np.asarray(vs, dtype=float)
            ax.fill_between(vt, vm - s, vm + s, alpha=0.2)
    ax.plot([0, vmax], [0, vmax], "k--", lw=1, label="ideal")
    ax.set_xlabel("commanded speed v* [m/s]")
    ax.set_ylabel("achieved speed along heading [m/s]")
    ax.grid(alpha=0.3)
    ax.legend()
    ax.set_title(title or "speed progression")
    return save_figure(fig, path)


def plot_recovery_timeline(
    env,
    t_fall_s,
    t_upright_s,
    duration_s: float,
    path: str | Path,
    kick_times_s: Sequence[float] = (),
    max_envs: int = 40,
    title: str = "",
) -> Path:
    """Falls as bars from their start to the first upright step, one line per rollout.

    env, t_fall_s, t_upright_s: (E,) per fall (t_upright_s NaN: never upright again,
    drawn to the end in red); duration_s: rollout length; kick_times_s: vertical lines.
    Shows the first `max_envs` rollouts that fell.
    """
    env = np.asarray(env, dtype=int)
    t0 = np.asarray(t_fall_s, dtype=float)
    t1 = np.asarray(t_upright_s, dtype=float)
    ids = list(dict.fromkeys(env.tolist()))[:max_envs]
    row = {e: i for i, e in enumerate(ids)}
    fig, ax = plt.subplots(figsize=(9, max(2.5, 0.22 * len(ids) + 1.2)))
    for k in kick_times_s:
        ax.axvline(k, color="0.6", lw=0.8, ls=":")
    for e, a, b in zip(env, t0, t1, strict=True):
        if e not in row:
            continue
        done = np.isfinite(b)
        end = b if done else duration_s
        ax.barh(row[e], end - a, left=a, height=0.6, color="tab:blue" if done else "tab:red")
    ax.set_yticks(range(len(ids)), [str(e) for e in ids], fontsize=7)
    ax.set_xlim(0, duration_s)
    ax.set_xlabel("time [s] (dotted: kicks; blue: fallen until upright; red: not upright again)")
    ax.set_ylabel("rollout")
    ax.set_title(title or "recovery timeline")
    return save_figure(fig, path)


def plot_stage_perplexity(
    perplexity: Mapping[str, Sequence[float]], num_codes: int | None, path: str | Path, title: str = ""
) -> Path:
    """Per-stage code perplexity, grouped bars per model (e.g. RT vs STE). perplexity: label -> (M,)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    k = max(len(perplexity), 1)
    width = 0.8 / k
    M = 0
    for i, (label, values) in enumerate(perplexity.items()):
        v = np.asarray(values, dtype=float)
        M = max(M, v.size)
        ax.bar(np.arange(1, v.size + 1) + (i - (k - 1) / 2) * width, v, width=width, label=label)
    if num_codes:
        ax.axhline(num_codes, color="k", ls="--", lw=1, label=f"uniform ({num_codes})")
    ax.set_xticks(range(1, M + 1))
    ax.set_xlabel("RVQ stage")
    ax.set_ylabel("perplexity")
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    ax.set_title(title or "per-stage perplexity")
    return save_figure(fig, path)


# --------------------------------------------------------------------------- a result's report


def _has(result: Result, table: str, cols: Sequence[str]) -> bool:
    t = result.tables.get(table)
    return t is not None and all(c in {x.name for x in t.columns} for c in cols)


def write_report(result: Result, out_dir: str | Path, duration_s: float | None = None) -> list[Path]:
    """Write report.md and the plots the result's tables allow into out_dir. -> the files written.

    duration_s: rollout length for the recovery timeline (default: the latest time in the falls table).
    """
    out = Path(out_dir)
    files = [atomic_write_bytes(out / "report.md", markdown_report(result).encode())]
    label = f"{result.label} ({result.protocol.name})"
    if _has(result, "segments", ("cmd_vx_mps", "cmd_vy_mps", "cmd_wz_radps", "vx_mps", "vy_mps", "wz_radps")):
        t = result.tables["segments"]
        cmd = np.stack([t.array(c) for c in ("cmd_vx_mps", "cmd_vy_mps", "cmd_wz_radps")], -1)
        ach = np.stack([t.array(c) for c in ("vx_mps", "vy_mps", "wz_radps")], -1)
        files.append(plot_command_vs_achieved(cmd, ach, out / "velocity_command_vs_achieved.png", label))
    if _has(result, "speed", ("v_target_mps", "v_mean_mps")):
        t = result.tables["speed"]
        vt, vm = t.array("v_target_mps"), t.array("v_mean_mps")
        levels = np.unique(vt[np.isfinite(vt)])
        means = [np.nanmean(vm[vt == v]) if np.isfinite(vm[vt == v]).any() else np.nan for v in levels]
        stds = [np.nanstd(vm[vt == v]) if np.isfinite(vm[vt == v]).any() else np.nan for v in levels]
        files.append(plot_speed_progression({result.label: (levels, means, stds)}, out / "speed_progression.png"))
    if _has(result, "falls", ("env", "t_fall_s", "t_upright_s")):
        t = result.tables["falls"]
        t0, t1 = t.array("t_fall_s"), t.array("t_upright_s")
        if duration_s is None:
            finite = np.concatenate([t0[np.isfinite(t0)], t1[np.isfinite(t1)]])
            duration_s = float(finite.max()) + 1.0 if finite.size else 1.0
        files.append(
            plot_recovery_timeline(t.array("env"), t0, t1, duration_s, out / "recovery_timeline.png", title=label)
        )
    if _has(result, "stages", ("stage", "perplexity")):
        t = result.tables["stages"]
        order = np.argsort(t.array("stage"))
        files.append(
            plot_stage_perplexity({result.label: t.array("perplexity")[order]}, None, out / "stage_perplexity.png")
        )
    return files
