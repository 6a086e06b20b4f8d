"""Training curves: the PNG is written from a CSV log and names the cards the run trained on."""

from __future__ import annotations

import math
from pathlib import Path

from hmpzoo.train.curves import devices, eval_series, plot_distill_log, plot_eval_log, plot_training_log, read_log


def test_curves_from_a_log_with_two_cards(tmp_path: Path) -> None:
    log = tmp_path / "train_log.csv"
    rows = ["iteration,collect_s,learn_s,steps_per_s,reward,rollout_reward,device,r_body_pos,episode_length_s"]
    card = ["NVIDIA H100"] * 3 + ["NVIDIA H200"] * 3
    rows += [f"{i},0.5,0.3,1000,{0.01 * i},{0.01 * i},{card[i]},0.5,{i}" for i in range(6)]
    log.write_text("\n".join(rows) + "\n")
    assert devices(log) == ["NVIDIA H100", "NVIDIA H200"]
    cols = read_log(log)
    assert "device" not in cols and cols["episode_length_s"] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    png = plot_training_log(log, tmp_path / "curves.png", "run")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_curves_of_a_log_whose_sampling_columns_start_at_a_resume(tmp_path: Path) -> None:
    """Rows written before the start-sampling columns existed leave them empty (`CsvLog` widens the header)."""
    from hmpzoo.train.csv_log import CsvLog

    log = tmp_path / "train_log.csv"
    base = {"steps_per_s": 1000.0, "reward": 0.1, "action_std": 0.5, "r_body_pos": 0.5, "device": "cpu"}
    for i in range(3):
        CsvLog(log).write({"iteration": i, **base})
    sampling = {"sampling_entropy": 0.8, "sampling_top_clip_share": 0.3, "sampling_top_clip_base_share": 0.26}
    for i in (3, 4):  # a resumed chunk (a new CsvLog on the file) logs three more columns
        CsvLog(log).write({"iteration": i, **base, **sampling})
    cols = read_log(log)
    assert len(cols["iteration"]) == 5 and math.isnan(cols["sampling_entropy"][0])
    assert cols["sampling_top_clip_share"][3] == 0.3
    png = plot_training_log(log, tmp_path / "curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_distillation_curves_from_a_log_with_inactive_stages(tmp_path: Path) -> None:
    log = tmp_path / "distill_log.csv"
    stages = [f"perplexity_{m}" for m in (1, 2)] + [f"usage_{m}" for m in (1, 2)]
    head = "iteration,loss_action,loss_magnitude,loss_temporal,loss_commit,y_norm,yhat_norm,quant_error,"
    rows = [head + ",".join(stages) + ",perplexity_mean,device"]
    # stage 2 inactive (quantizer dropout) at odd iterations: an empty cell
    rows += [f"{i},0.1,0.01,0.02,0.003,1.0,0.9,0.3,300,{'' if i % 2 else 200},0.5,{'' if i % 2 else 0.4},250,cpu"
             for i in range(6)]  # fmt: skip
    log.write_text("\n".join(rows) + "\n")
    assert math.isnan(read_log(log)["perplexity_2"][1])
    png = plot_distill_log(log, tmp_path / "curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluation_curves_keep_protocols_apart(tmp_path: Path) -> None:
    """`eval_log.csv`: metrics with CIs and one without; a run whose evaluation changed protocol part-way."""

    log = tmp_path / "eval_log.csv"
    rows = ["iteration,protocol,err,err_ci_low,err_ci_high,rate,eval_s"]
    # the last CI leaves out its point (a percentile bootstrap of a ratio can): drawn, not refused
    rows += ["500,p64,80,75,85,0.4,3", "1000,p64,70,66,74,0.3,3", "1500,p1024,65,66,67,0.2,24"]
    log.write_text("\n".join(rows) + "\n")
    assert "protocol" not in read_log(log)  # a text column
    series = eval_series(log)
    assert list(series) == ["p64", "p1024"]
    assert series["p64"]["err"] == ([500.0, 1000.0], [80.0, 70.0], [5.0, 4.0], [5.0, 4.0])
    assert series["p1024"]["err"] == ([1500.0], [65.0], [0.0], [2.0])  # the CI above its point: clamped at 0
    assert all(math.isnan(v) for v in series["p64"]["rate"][2])  # no CI columns: no error bars
    png = plot_eval_log(log, tmp_path / "eval_curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
