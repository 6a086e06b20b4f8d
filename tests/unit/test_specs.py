"""Spec loading: extends, overrides, and errors that name file, line and field."""

from __future__ import annotations

from pathlib import Path

import pytest

from hmpzoo.specs.kinds import load_any
from hmpzoo.specs.loader import SpecError, load_spec
from hmpzoo.specs.run import RunSpec

ROOT = Path(__file__).resolve().parents[2]


def write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_defaults_match_the_paper() -> None:
    s = RunSpec()
    assert (s.sim.timestep, s.sim.substeps, s.sim.control_dt) == (0.005, 4, 0.02)
    assert s.sim.solver.iterations == 10 and s.sim.solver.ls_iterations == 20
    assert s.randomization.foot_friction == (0.3, 1.2)


def test_extends_and_override(tmp_path: Path) -> None:
    write(tmp_path, "base.yaml", "name: base\nsim:\n  num_envs: 8\n  threads: 2\n")
    child = write(tmp_path, "child.yaml", "extends: base.yaml\nsim:\n  num_envs: 16\n")
    s = load_spec(RunSpec, child, ["sim.threads=1", "seed=7"])
    assert (s.name, s.sim.num_envs, s.sim.threads, s.seed) == ("base", 16, 1, 7)


def test_unknown_key_names_file_line_and_suggests(tmp_path: Path) -> None:
    p = write(tmp_path, "bad.yaml", "name: x\nsim:\n  backend: mujoco\n  num_envz: 3\n")
    with pytest.raises(SpecError, match=r"bad\.yaml:4: sim\.num_envz: unknown field \(did you mean num_envs\?\)"):
        load_spec(RunSpec, p)


def test_wrong_type_names_line(tmp_path: Path) -> None:
    p = write(tmp_path, "bad.yaml", "sim:\n  num_envs: lots\n")
    with pytest.raises(SpecError, match=r"bad\.yaml:2: sim\.num_envs: .*integer.*'lots'"):
        load_spec(RunSpec, p)


def test_error_in_parent_points_at_parent(tmp_path: Path) -> None:
    write(tmp_path, "base.yaml", "sim:\n  timestep: -1\n")
    child = write(tmp_path, "child.yaml", "extends: base.yaml\nname: c\n")
    with pytest.raises(SpecError, match=r"base\.yaml:2: sim\.timestep"):
        load_spec(RunSpec, child)


def test_override_errors_name_the_override(tmp_path: Path) -> None:
    p = write(tmp_path, "ok.yaml", "name: x\n")
    with pytest.raises(SpecError, match=r"--set sim\.num_envs=-2: sim\.num_envs"):
        load_spec(RunSpec, p, ["sim.num_envs=-2"])
    with pytest.raises(SpecError, match="expected dotted.key=value"):
        load_spec(RunSpec, p, ["sim.num_envs"])


def test_mujoco_backend_refuses_cuda(tmp_path: Path) -> None:
    p = write(tmp_path, "gpu.yaml", "sim:\n  backend: mujoco\n  device: cuda\n")
    with pytest.raises(SpecError, match=r"gpu\.yaml:2: sim: .*mujoco backend runs on the CPU"):
        load_spec(RunSpec, p)


def test_extends_cycle_and_missing_file(tmp_path: Path) -> None:
    write(tmp_path, "a.yaml", "extends: b.yaml\n")
    write(tmp_path, "b.yaml", "extends: a.yaml\n")
    with pytest.raises(SpecError, match="extends itself"):
        load_spec(RunSpec, tmp_path / "a.yaml")
    with pytest.raises(SpecError, match="no such spec file"):
        load_spec(RunSpec, tmp_path / "nope.yaml")


def test_yaml_syntax_error_has_line(tmp_path: Path) -> None:
    p = write(tmp_path, "bad.yaml", "name: x\nsim: [1, 2\n")
    with pytest.raises(SpecError, match=r"bad\.yaml:\d+: not valid YAML"):
        load_spec(RunSpec, p)


def test_duplicate_key_refused(tmp_path: Path) -> None:
    p = write(tmp_path, "dup.yaml", "name: x\nname: y\n")
    with pytest.raises(SpecError, match=r"dup\.yaml:2: name: duplicate key"):
        load_spec(RunSpec, p)


def test_unknown_kind(tmp_path: Path) -> None:
    p = write(tmp_path, "k.yaml", "kind: nonsense\n")
    with pytest.raises(SpecError, match=r"k\.yaml:1: kind: unknown spec kind"):
        load_any(p)


def test_every_committed_spec_validates() -> None:
    files = sorted((ROOT / "specs").rglob("*.yaml"))
    assert files
    for f in files:
        load_any(f)
