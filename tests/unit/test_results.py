"""Protocol specs, Result round trips, refusal of tampered files, and comparisons."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hmpzoo.eval.protocol import ProtocolSpec, load_protocol, protocols_dir
from hmpzoo.eval.results import (
    Column,
    Provenance,
    ResultError,
    Table,
    collect_provenance,
    compare_results,
    make_result,
    read_result,
    write_result,
)
from hmpzoo.specs.kinds import load_any
from hmpzoo.specs.loader import SpecError

COLUMNS = [
    Column(name="env", type="int"),
    Column(name="lin_vel_rmse_mps", type="float", unit="m/s"),
    Column(name="ang_vel_rmse_radps", type="float", unit="rad/s"),
    Column(name="fell", type="bool"),
]


def _table(n: int = 64, shift: float = 0.0, seed: int = 0, fall_p: float = 0.1) -> Table:
    rng = np.random.default_rng(seed)
    base = np.random.default_rng(100).normal(0.5, 0.15, n)  # shared per-env difficulty
    lin = base + shift + rng.normal(0, 0.01, n)
    lin[3] = np.nan  # a rollout that fell at its first step: no scored step
    return Table.from_columns(
        COLUMNS,
        {
            "env": np.arange(n),
            "lin_vel_rmse_mps": lin,
            "ang_vel_rmse_radps": rng.normal(1.0, 0.4, n),
            "fell": rng.random(n) < fall_p,
        },
    )


def _prov(**kw) -> Provenance:
    args = dict(backend="mujoco", device="cpu", seeds=[1], wall_time_s=12.5, dataset="synthetic")
    args.update(kw)
    return collect_provenance(**args)


@pytest.fixture(scope="module")
def protocol() -> ProtocolSpec:
    return load_protocol("velocity_tracking_cpu64")


# --------------------------------------------------------------------------- protocols


def test_every_shipped_protocol_loads_and_cpu_variants_extend():
    files = sorted(protocols_dir().glob("*.yaml"))
    names = {f.stem for f in files}
    for task in ("tracking_fidelity", "velocity_tracking", "speed_progression", "navigation", "recovery", "codebook"):
        assert task in names and f"{task}_cpu64" in names
    for f in files:
        spec = load_any(f)
        assert isinstance(spec, ProtocolSpec) and spec.name == f.stem
        assert spec.settings is not None and spec.metrics
        if f.stem.endswith("_cpu64"):
            full = load_protocol(f.stem.removesuffix("_cpu64"))
            assert spec.num_envs == 64 and full.num_envs == 1024
            assert spec.duration_s == full.duration_s and spec.metrics == full.metrics
            assert spec.content_hash() != full.content_hash()


def test_paper_settings():
    v = load_protocol("velocity_tracking")
    c = v.velocity_tracking.commands
    assert (v.num_envs, v.duration_s, v.seed) == (1024, 30.0, 1)
    assert (c.vx_mps.low, c.vx_mps.high, c.vy_mps.low, c.vy_mps.high) == (-1, 3, -1, 1)
    assert (c.wz_radps.low, c.wz_radps.high) == (-3, 3)
    s = load_protocol("speed_progression").speed_progression
    assert s.speeds_mps == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0] and s.hold_s == 5.0
    r = load_protocol("recovery").recovery
    assert r.kick_interval_s == 5.0 and {(k.axis, k.speed_mps) for k in r.kicks} == {
        ("sagittal", 5.0),
        ("lateral", 3.0),
    }
    nav = load_protocol("navigation").navigation
    assert [s.name for s in nav.sequences] == ["slalom", "circle", "high_curvature"]
    circle = nav.sequences[1].goals()
    assert all(math.hypot(x, y - 3.0) == pytest.approx(3.0) for x, y in circle)
    assert circle[-1] == pytest.approx((0.0, 0.0), abs=1e-9)


def test_protocol_hash_is_content_hash(protocol, tmp_path):
    same = load_protocol(protocols_dir() / "velocity_tracking_cpu64.yaml")
    assert same.content_hash() == protocol.content_hash()
    assert len(protocol.content_hash()) == 64
    changed = load_protocol("velocity_tracking_cpu64", ["velocity_tracking.commands.resample_s=4.0"])
    assert changed.content_hash() != protocol.content_hash()
    # formatting and key order of the YAML do not matter, only the resolved content
    data = json.loads(protocol.canonical_json())
    (tmp_path / "p.yaml").write_text(json.dumps(data, indent=3))  # JSON is YAML
    assert load_protocol(tmp_path / "p.yaml").content_hash() == protocol.content_hash()


def test_protocol_errors(tmp_path):
    with pytest.raises(SpecError, match="unknown protocol"):
        load_protocol("no_such_protocol")
    bad = tmp_path / "bad.yaml"
    bad.write_text("extends: " + str(protocols_dir() / "velocity_tracking.yaml") + "\nrecovery: {}\nname: bad\n")
    with pytest.raises(SpecError, match="do not belong"):
        load_protocol(bad)
    bad.write_text("extends: " + str(protocols_dir() / "velocity_tracking.yaml") + "\nnum_envz: 3\n")
    with pytest.raises(SpecError, match="num_envz: unknown field"):
        load_protocol(bad)


# --------------------------------------------------------------------------- results


def test_make_result_aggregates(protocol):
    t = _table()
    r = make_result(protocol, {"episodes": t}, _prov(), label="baseline")
    lin = r.aggregate("lin_vel_rmse")
    x = t.array("lin_vel_rmse_mps")
    assert lin.n == 63 and lin.value == pytest.approx(np.nanmean(x))
    assert lin.std == pytest.approx(np.nanstd(x, ddof=1))
    assert lin.ci_low < lin.value < lin.ci_high and lin.unit == "m/s" and lin.direction == "lower"
    fr = r.aggregate("fall_rate")
    assert fr.value == pytest.approx(100.0 * np.mean(t.array("fell"))) and fr.unit == "%"
    assert r.protocol.sha256 == protocol.content_hash() and r.protocol.version == protocol.version
    assert r.provenance.versions["torch"] and r.provenance.hmpzoo_version


def test_round_trip_and_atomic_write(protocol, tmp_path):
    r = make_result(protocol, {"episodes": _table()}, _prov(checkpoints={"policy": "a" * 64}), label="x")
    path = write_result(r, tmp_path / "out")
    assert path.name == "result.json"
    assert sorted(p.name for p in path.parent.iterdir()) == ["result.json"]  # no temp file left
    back = read_result(path.parent)
    assert back == r
    assert back.rows[3]["lin_vel_rmse_mps"] is None  # NaN is stored as null, read back as missing
    # overwriting replaces the file whole
    r2 = make_result(protocol, {"episodes": _table(shift=0.2)}, _prov(), label="y")
    write_result(r2, tmp_path / "out")
    assert read_result(path).label == "y"


def test_tampered_aggregate_is_refused(protocol, tmp_path):
    path = write_result(make_result(protocol, {"episodes": _table()}, _prov(), label="x"), tmp_path)
    data = json.loads(path.read_text())
    data["aggregates"][0]["value"] = 0.40
    path.write_text(json.dumps(data))
    with pytest.raises(ResultError, match=r"lin_vel_rmse.*does not follow from the rows"):
        read_result(path)
    # a row edited without its aggregates is refused too
    data = json.loads(
        write_result(make_result(protocol, {"episodes": _table()}, _prov(), label="x"), tmp_path).read_text()
    )
    data["tables"]["episodes"]["rows"][0]["fell"] = not data["tables"]["episodes"]["rows"][0]["fell"]
    path.write_text(json.dumps(data))
    with pytest.raises(ResultError, match="fall_rate"):
        read_result(path)
    # and so is a CI edit
    data = json.loads(
        write_result(make_result(protocol, {"episodes": _table()}, _prov(), label="x"), tmp_path).read_text()
    )
    data["aggregates"][1]["ci_high"] *= 1.01
    path.write_text(json.dumps(data))
    with pytest.raises(ResultError, match="ci_high"):
        read_result(path)


def test_malformed_results_are_refused(protocol, tmp_path):
    with pytest.raises(ResultError, match="cannot read"):
        read_result(tmp_path / "missing.json")
    (tmp_path / "r.json").write_text("{not json")
    with pytest.raises(ResultError, match="r.json"):
        read_result(tmp_path / "r.json")
    with pytest.raises(ValueError, match="column 'fell' is bool"):
        Table(columns=COLUMNS, rows=[{"env": 0, "lin_vel_rmse_mps": 1.0, "ang_vel_rmse_radps": 1.0, "fell": 1}])
    with pytest.raises(ValueError, match="undeclared"):
        Table(columns=COLUMNS[:1], rows=[{"env": 0, "extra": 1.0}])
    with pytest.raises(ResultError, match="no table 'episodes'"):
        make_result(protocol, {"other": _table()}, _prov(), label="x")
    with pytest.raises(ValueError, match="sha256"):
        _prov(checkpoints={"policy": "abc"})


def test_filtered_ratio_and_scaled_aggregates():
    spec = load_protocol("recovery_cpu64")
    ep = Table.from_columns(
        [
            Column(name="env", type="int"),
            Column(name="falls", type="int"),
            Column(name="falls_counted", type="int"),
            Column(name="recovered", type="int"),
            Column(name="fell", type="bool"),
        ],
        {
            "env": [0, 1, 2, 3],
            "falls": [2, 1, 0, 3],
            "falls_counted": [2, 1, 0, 2],
            "recovered": [2, 0, 0, 2],
            "fell": [True, True, False, True],
        },
    )
    falls = Table.from_columns(
        [
            Column(name="env", type="int"),
            Column(name="t_fall_s", type="float"),
            Column(name="t_upright_s", type="float"),
            Column(name="recovery_time_s", type="float"),
            Column(name="recovered", type="bool"),
            Column(name="censored", type="bool"),
        ],
        {
            "env": [0, 0, 1, 3, 3, 3],
            "t_fall_s": [5.2, 10.3, 5.1, 5.5, 15.2, 29.5],
            "t_upright_s": [6.2, 12.3, np.nan, 7.0, 17.2, np.nan],
            "recovery_time_s": [1.0, 2.0, np.nan, 1.5, 2.0, np.nan],
            "recovered": [True, True, False, True, True, False],
            "censored": [False, False, False, False, False, True],
        },
    )
    r = make_result(spec, {"episodes": ep, "falls": falls}, _prov(), label="rec")
    assert r.aggregate("recovered_share").value == pytest.approx(100.0 * 4 / 5)
    t = r.aggregate("time_back_upright")
    assert t.value == pytest.approx(1.625) and t.n == 4 and t.std == pytest.approx(np.std([1, 2, 1.5, 2], ddof=1))
    assert r.aggregate("falls_per_rollout").value == pytest.approx(1.5)


# --------------------------------------------------------------------------- comparison


def test_compare_pairs_rows_by_env_and_detects_a_shift(protocol):
    a = make_result(protocol, {"episodes": _table(seed=1)}, _prov(), label="a")
    b = make_result(protocol, {"episodes": _table(seed=2, shift=0.02)}, _prov(), label="b")
    comps, warnings = compare_results(a, b)
    assert warnings == []
    lin = next(c for c in comps if c.name == "lin_vel_rmse")
    assert lin.paired and lin.test.p_value < 1e-6 and lin.verdict == "worse"
    assert lin.test.ci_low > 0.01 and lin.test.ci_high < 0.03
    assert {t.name for t in lin.others} >= {"Wilcoxon signed-rank", "paired t-test", "paired bootstrap"}
    ang = next(c for c in comps if c.name == "ang_vel_rmse")
    assert ang.verdict in ("n.s.", "better", "worse") and ang.paired


def test_compare_unpaired_when_keys_differ(protocol):
    a = make_result(protocol, {"episodes": _table(n=64, seed=1)}, _prov(), label="a")
    b = make_result(protocol, {"episodes": _table(n=40, seed=2, shift=0.02)}, _prov(dataset="other"), label="b")
    comps, warnings = compare_results(a, b)
    lin = next(c for c in comps if c.name == "lin_vel_rmse")
    assert not lin.paired and "Welch" in lin.test.name
    assert lin.test.p_value > 0.05  # the shift is small against the spread between rollouts
    assert any("datasets differ" in w for w in warnings)


def test_compare_refuses_different_protocols(protocol):
    a = make_result(protocol, {"episodes": _table()}, _prov(), label="a")
    other = load_protocol("velocity_tracking")
    b = make_result(other, {"episodes": _table()}, _prov(), label="b")
    with pytest.raises(ResultError, match="different protocols"):
        compare_results(a, b)


def test_git_state_of_an_archive_comes_from_the_environment(monkeypatch) -> None:
    """Code unpacked from `git archive` (the GPU machine) has no .git: HMPZOO_GIT_COMMIT names its commit."""
    from hmpzoo.eval.results import git_state

    monkeypatch.setenv("HMPZOO_GIT_COMMIT", "a" * 40)
    assert git_state() == ("a" * 40, False)
