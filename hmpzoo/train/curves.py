"""Training curves as PNG, from a run's CSV log: PPO (reward, episode length, reward terms, throughput, action
std, start sampling or curriculum level) or distillation (losses, latent norms, per-stage perplexity and code
usage); and the evaluations during training (`eval_log.csv`: each metric with its 95% CI against the iteration)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

from hmpzoo.eval.report import plt, save_figure


def read_log(path: Path) -> dict[str, list[float]]:
    """Numeric columns of a training CSV log: name -> values by row (NaN where empty)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    cols: dict[str, list[float]] = {}
    for name in rows[0] if rows else []:
        try:
            cols[name] = [float(r[name]) if r[name] not in ("", None) else math.nan for r in rows]
        except ValueError:
            continue  # a text column (device name)
    return cols


def devices(path: Path) -> list[str]:
    """The `device` column's distinct values, in order of first appearance (the cards a run trained on)."""
    with open(path, newline="") as f:
        return list(dict.fromkeys(r["device"] for r in csv.DictReader(f) if r.get("device")))


def plot_training_log(log_csv: Path, png: Path, title: str = "") -> Path:
    """Six panels against the iteration: reward per step (mean over the rollout), episode length, reward terms,
    env steps/s, the policy's action std, and the tracking task's start sampling (normalised entropy of the bin
    distribution, the most-drawn clip's share of starts and its base share) or, for other tasks, the curriculum
    level. The title ends with the cards of the log's `device` column."""
    c = read_log(log_csv)
    it = c["iteration"]
    missing = [math.nan] * len(it)
    fig, ax = plt.subplots(3, 2, figsize=(11, 10), sharex=True, layout="constrained")
    ax[0, 0].plot(it, c.get("rollout_reward", c["reward"]))
    ax[0, 0].set_ylabel("mean reward / step")
    ax[0, 1].plot(it, c.get("episode_length_s", missing))
    ax[0, 1].set_ylabel("episode length (s)")
    for name in sorted(k for k in c if k.startswith("r_")):
        ax[1, 0].plot(it, c[name], label=name[2:], lw=1)
    ax[1, 0].set_ylabel("reward term / s of episode")
    ax[1, 0].legend(fontsize=7, ncol=2)
    ax[1, 1].plot(it, c["steps_per_s"])
    ax[1, 1].set_ylabel("env steps / s")
    ax[2, 0].plot(it, c.get("action_std", missing))
    ax[2, 0].set_ylabel("action std (mean over joints)")
    if "sampling_entropy" in c:
        for name, label in (("sampling_entropy", "entropy / log(bins)"), ("sampling_top_clip_share", "top clip"),
                            ("sampling_top_clip_base_share", "top clip, base")):  # fmt: skip
            ax[2, 1].plot(it, c.get(name, missing), label=label, lw=1)
        ax[2, 1].set_ylabel("start sampling")
        ax[2, 1].legend(fontsize=7)
    else:
        ax[2, 1].plot(it, c.get("curriculum_level", missing))
        ax[2, 1].set_ylabel("curriculum level")
    return _finish(fig, ax, "PPO iteration", log_csv, png, title)


def plot_distill_log(log_csv: Path, png: Path, title: str = "") -> Path:
    """Four panels against the iteration: the loss terms (log scale), |y|, |y_hat| and |y - y_hat|, each stage's
    perplexity (of K codes) and code usage. The title ends with the cards of the log's `device` column."""
    c = read_log(log_csv)
    it = c["iteration"]
    fig, ax = plt.subplots(2, 2, figsize=(11, 7), sharex=True, layout="constrained")
    for name in ("loss_action", "loss_magnitude", "loss_temporal", "loss_commit"):
        ax[0, 0].plot(it, c[name], label=name[5:], lw=1)
    ax[0, 0].set_yscale("log")
    ax[0, 0].set_ylabel("loss term (unweighted)")
    ax[0, 0].legend(fontsize=7)
    for name, label in (("y_norm", "|y|"), ("yhat_norm", "|y_hat|"), ("quant_error", "|y - y_hat|")):
        ax[0, 1].plot(it, c[name], label=label, lw=1)
    ax[0, 1].set_ylabel("latent norm")
    ax[0, 1].legend(fontsize=7)
    stages = sorted(int(k.split("_")[1]) for k in c if k.startswith("perplexity_") and k[11:].isdigit())
    for m in stages:
        ax[1, 0].plot(it, c[f"perplexity_{m}"], label=f"stage {m}", lw=1)
        ax[1, 1].plot(it, c[f"usage_{m}"], label=f"stage {m}", lw=1)
    ax[1, 0].set_ylabel("perplexity (batch)")
    ax[1, 0].legend(fontsize=7, ncol=2)
    ax[1, 1].set_ylabel("share of codes used (batch)")
    return _finish(fig, ax, "distillation iteration", log_csv, png, title)


def eval_series(log_csv: Path) -> dict[str, dict[str, tuple[list[float], list[float], list[float], list[float]]]]:
    """`eval_log.csv` (`hmpzoo.train.evaluation`) as {protocol: {metric: (iterations, values, below, above)}}: rows
    kept apart by protocol, in log order; below/above are the distances to the 95% CI's ends (error bars), clamped at
    0 (a percentile-bootstrap CI of a ratio can, rarely, leave out its point), NaN for a metric without a CI."""
    c = read_log(log_csv)
    with open(log_csv, newline="") as f:
        protocol = [r.get("protocol") or "" for r in csv.DictReader(f)]
    names = [k for k in c if k not in ("iteration", "eval_s") and not k.endswith(("_ci_low", "_ci_high"))]
    out: dict = {}
    for p in dict.fromkeys(protocol):
        idx = [i for i, q in enumerate(protocol) if q == p]
        series = {}
        for name in names:
            y = [c[name][i] for i in idx]
            lo = c.get(f"{name}_ci_low", [math.nan] * len(protocol))
            hi = c.get(f"{name}_ci_high", [math.nan] * len(protocol))
            below = [max(v - lo[i], 0.0) if not math.isnan(lo[i]) else math.nan for v, i in zip(y, idx, strict=True)]
            above = [max(hi[i] - v, 0.0) if not math.isnan(hi[i]) else math.nan for v, i in zip(y, idx, strict=True)]
            series[name] = ([c["iteration"][i] for i in idx], y, below, above)
        out[p] = series
    return out


def plot_eval_log(log_csv: Path, png: Path, title: str = "") -> Path:
    """One panel per metric of `eval_log.csv`: its value and 95% CI (error bars: evaluations are sparse, often a
    single point) against the iteration, a line per protocol (`eval_series`)."""
    series = eval_series(log_csv)
    names = list(next(iter(series.values()), {}))
    cols = min(3, max(len(names), 1))
    rows = max(math.ceil(len(names) / cols), 1)
    fig, ax = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), layout="constrained", squeeze=False)
    for a, name in zip(ax.flat, names, strict=False):
        for p, metrics in series.items():
            x, y, below, above = metrics[name]
            has_ci = not all(math.isnan(v) for v in below)
            a.errorbar(x, y, yerr=[below, above] if has_ci else None, marker="o", ms=3, capsize=3, label=p)
        a.set_ylabel(name)
        a.set_xlabel("training iteration")  # on every panel: the grid's last row may be partly empty
    if len(series) > 1:
        ax.flat[0].legend(fontsize=7)
    for a in list(ax.flat)[len(names) :]:
        a.axis("off")
    return _finish(fig, ax, "training iteration", log_csv, png, " · ".join([title or log_csv.parent.name, *series]))


def _finish(fig, ax, xlabel: str, log_csv: Path, png: Path, title: str) -> Path:
    """Label the bottom row's x axes, title the figure (its title or the run folder, then the log's cards), save."""
    for a in ax[-1]:
        a.set_xlabel(xlabel)
    cards = devices(log_csv)
    fig.suptitle(" · ".join([title or log_csv.parent.name, *([", ".join(cards)] if cards else [])]))
    return save_figure(fig, png)


CURVES_FILE = "train_curves.png"  # beside the log in a run folder
EVAL_CURVES_FILE = "eval_curves.png"  # beside eval_log.csv
