"""Reports: tables render, Markdown and PNG files are written, `eval compare` runs."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
import typer
from rich.console import Console

from hmpzoo.cli.errors import run_guarded
from hmpzoo.cli.eval_compare import compare_cmd
from hmpzoo.eval import report
from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.results import Column, Table, collect_provenance, make_result, write_result

PNG = b"\x89PNG\r\n\x1a\n"


def _prov():
    return collect_provenance(backend="mujoco", device="cpu", seeds=[1], wall_time_s=3.0, dataset="synthetic")


def _velocity_result(shift: float = 0.0, label: str = "policy"):
    rng = np.random.default_rng(0)
    n = 32
    ep = Table.from_columns(
        [
            Column(name="env", type="int"),
            Column(name="lin_vel_rmse_mps", type="float"),
            Column(name="ang_vel_rmse_radps", type="float"),
            Column(name="fell", type="bool"),
        ],
        {
            "env": np.arange(n),
            "lin_vel_rmse_mps": np.linspace(0.3, 0.6, n) + shift,
            "ang_vel_rmse_radps": rng.normal(1.0, 0.3, n),
            "fell": np.arange(n) % 10 == 0,
        },
    )
    names = ["cmd_vx_mps", "cmd_vy_mps", "cmd_wz_radps", "vx_mps", "vy_mps", "wz_radps"]
    cmd = rng.uniform(-1, 1, (50, 3))
    seg = Table.from_columns(
        [Column(name="env", type="int"), Column(name="segment", type="int")]
        + [Column(name=c, type="float") for c in names],
        {
            "env": np.repeat(np.arange(10), 5),
            "segment": np.tile(np.arange(5), 10),
            **{c: v for c, v in zip(names, [*cmd.T, *(cmd + rng.normal(0, 0.1, cmd.shape)).T], strict=True)},
        },
    )
    spec = load_protocol("velocity_tracking_cpu64")
    return make_result(spec, {"episodes": ep, "segments": seg}, _prov(), label=label)


def test_tables_render():
    r = _velocity_result()
    console = Console(record=True, width=160)
    console.print(report.result_table(r))
    text = console.export_text()
    assert "lin_vel_rmse" in text and "velocity_tracking_cpu64" in text and "95% CI" in text
    md = report.markdown_table(r)
    assert md.count("\n") == 2 + len(r.aggregates)
    assert "| fall_rate | 12.5 |" in md  # 4 of 32 rollouts fell


def test_fmt():
    assert report.fmt(0.4567) == "0.457"
    assert report.fmt(62.24) == "62.2"
    assert report.fmt(1.3e-3) == "0.00130"
    assert report.fmt(2.5e-5) == "2.50e-05"
    assert report.fmt(None) == "—" and report.fmt(float("nan")) == "—"


def test_write_report_velocity(tmp_path):
    files = report.write_report(_velocity_result(), tmp_path)
    names = sorted(f.name for f in files)
    assert names == ["report.md", "velocity_command_vs_achieved.png"]
    assert (tmp_path / "velocity_command_vs_achieved.png").read_bytes()[:8] == PNG
    md = (tmp_path / "report.md").read_text()
    assert "sha256" in md and "synthetic" in md and "lin_vel_rmse" in md
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no temp files left


def test_markdown_report_of_a_tracking_result_has_a_per_clip_table():
    others = ("body_orient_error_rad", "joint_pos_error_rad", "action_norm", "action_rate")
    ep = Table.from_columns(
        [
            Column(name="env", type="int"),
            Column(name="body_pos_error_mm", type="float"),
            *(Column(name=c, type="float") for c in others),
            Column(name="terminated", type="bool"),
            Column(name="start_clip", type="str"),
            Column(name="terminated_clip", type="str"),
        ],
        {
            "env": np.arange(4),
            "body_pos_error_mm": [60.0, 70.0, 90.0, 50.0],
            **{c: np.ones(4) for c in others},
            "terminated": [False, True, True, False],
            "start_clip": ["walk", "walk", "fall", "walk"],
            "terminated_clip": ["", "jog", "fall", ""],
        },
    )
    r = make_result(load_protocol("tracking_fidelity_cpu64"), {"episodes": ep}, _prov(), label="expert")
    md = report.markdown_report(r)
    assert "## Per clip" in md
    # jog: no rollout started there, one terminated there; walk: 3 started (mean 60 mm), none ended there
    assert "| fall | 1 | 90.0 | 1 |" in md and "| jog | 0 | — | 1 |" in md and "| walk | 3 | 60.0 | 0 |" in md
    assert "## Per clip" not in report.markdown_report(_velocity_result())


def test_write_report_speed_recovery_codebook_tables(tmp_path):
    spec = load_protocol("speed_progression_cpu64")
    v = np.repeat(spec.speed_progression.speeds_mps, 8)
    speed = Table.from_columns(
        [
            Column(name="env", type="int"),
            Column(name="v_target_mps", type="float"),
            Column(name="v_mean_mps", type="float"),
            Column(name="lin_vel_rmse_mps", type="float"),
            Column(name="fell", type="bool"),
            Column(name="action_rate", type="float"),
        ],
        {
            "env": np.tile(np.arange(8), 7),
            "v_target_mps": v,
            "v_mean_mps": 0.95 * v,
            "lin_vel_rmse_mps": 0.05 * v + 0.1,
            "fell": np.zeros(56, dtype=bool),
            "action_rate": np.full(56, 0.1),
        },
    )
    ep = Table.from_columns(
        [Column(name="env", type="int"), Column(name="fell", type="bool")],
        {"env": np.arange(8), "fell": np.zeros(8, dtype=bool)},
    )
    falls = Table.from_columns(
        [
            Column(name="env", type="int"),
            Column(name="t_fall_s", type="float"),
            Column(name="t_upright_s", type="float"),
        ],
        {"env": [0, 0, 3], "t_fall_s": [5.2, 10.4, 15.1], "t_upright_s": [6.5, np.nan, 16.0]},
    )
    stages = Table.from_columns(
        [Column(name="stage", type="int"), Column(name="perplexity", type="float")],
        {"stage": np.arange(1, 9), "perplexity": np.linspace(900, 600, 8)},
    )
    r = make_result(spec, {"episodes": ep, "speed": speed, "falls": falls, "stages": stages}, _prov(), label="d5")
    assert r.aggregate("v_mean@3.0").value == pytest.approx(2.85)
    assert r.aggregate("v_mean@3.0").n == 8
    files = {f.name for f in report.write_report(r, tmp_path / "rep", duration_s=30.0)}
    assert files == {"report.md", "speed_progression.png", "recovery_timeline.png", "stage_perplexity.png"}
    for f in files - {"report.md"}:
        assert (tmp_path / "rep" / f).read_bytes()[:8] == PNG


def test_plot_functions_write_pngs(tmp_path):
    t = np.linspace(0, 4, 200)
    cmd = np.stack([np.ones_like(t), np.zeros_like(t), 0.5 * np.ones_like(t)], -1)
    p = report.plot_velocity_tracking(cmd, cmd + 0.05 * np.sin(t)[:, None], 0.02, tmp_path / "v.png")
    p2 = report.plot_speed_progression(
        {"M_act 3": ([0, 1.5, 3], [0, 1.4, 2.9], None), "M_act 1": ([0, 1.5, 3], [0, 0.2, 0.0], [0, 0.1, 0.1])},
        tmp_path / "s.png",
    )
    p3 = report.plot_stage_perplexity({"RT": np.full(8, 728.0), "STE": np.full(8, 684.0)}, 1024, tmp_path / "p.png")
    p4 = report.plot_recovery_timeline([], [], [], 30.0, tmp_path / "r.png", kick_times_s=[5, 10])
    for f in (p, p2, p3, p4):
        assert f.read_bytes()[:8] == PNG and f.stat().st_size > 1000


def _cli(argv, monkeypatch, capsys):
    app = typer.Typer()
    app.command("compare")(compare_cmd)
    app.command("noop")(lambda: None)  # keep `compare` a subcommand
    monkeypatch.setattr(sys, "argv", ["hmpzoo", *argv])
    monkeypatch.setenv("COLUMNS", "220")
    code = run_guarded(app)
    return code, capsys.readouterr()


def test_compare_cli(tmp_path, monkeypatch, capsys):
    a = write_result(_velocity_result(label="a"), tmp_path / "a")
    b = write_result(_velocity_result(shift=0.05, label="b"), tmp_path / "b")
    code, out = _cli(["compare", str(a), str(b.parent)], monkeypatch, capsys)
    assert code == 0, out.err
    assert "lin_vel_rmse" in out.out and "worse" in out.out and "paired" in out.out
    # a tampered file: one line on stderr, exit code 2
    data = json.loads(b.read_text())
    data["aggregates"][0]["n"] = 31
    b.write_text(json.dumps(data))
    code, out = _cli(["compare", str(a), str(b)], monkeypatch, capsys)
    assert code == 2 and out.err.startswith("error: ") and out.err.count("\n") == 1
    assert "does not follow from the rows" in out.err
