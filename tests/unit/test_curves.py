"""Training curves: the PNG is written from a CSV log and names the cards the run trained on."""

from __future__ import annotations

from pathlib import Path

from hmpzoo.train.curves import devices, plot_training_log, read_log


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
