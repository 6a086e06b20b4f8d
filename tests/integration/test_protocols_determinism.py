"""Determinism on the mujoco backend (issue 6 item 5): the same protocol and seed give the same aggregates and
rows, twice in a row and whatever the thread count."""

from __future__ import annotations

from hmpzoo.eval.protocol import load_protocol
from hmpzoo.eval.runner import run_protocol
from hmpzoo.sim.config import SimSpec
from hmpzoo.specs.run import RunSpec


def _run(threads: int, seed: int = 1):
    p = load_protocol("velocity_tracking", ["num_envs=4", "duration_s=2", "bootstrap.n_resamples=500", f"seed={seed}"])
    result = run_protocol(p, "builtin:hold_current", RunSpec(sim=SimSpec(threads=threads)))
    aggs = [(a.name, a.value, a.ci_low, a.ci_high, a.std, a.n) for a in result.aggregates]
    return aggs, result.tables


def test_velocity_tracking_is_deterministic_across_runs_and_threads() -> None:
    a1, t1 = _run(threads=1)
    a1b, t1b = _run(threads=1)
    a2, t2 = _run(threads=2)
    assert a1 == a1b == a2
    assert t1 == t1b == t2
    rows = t1["episodes"].rows
    assert len({r["lin_vel_rmse_mps"] for r in rows}) == len(rows)  # rows differ: random commands per env
    a3, _ = _run(threads=1, seed=2)
    assert a3 != a1  # the seed matters


def test_every_policy_gets_the_same_commands_up_to_its_first_fall() -> None:
    """Per-env random streams: a rollout's draws depend on its own history only, so two policies that fall at
    different times are still scored on the same commands (the rows pair up exactly)."""
    p = load_protocol("velocity_tracking", ["num_envs=4", "duration_s=3", "velocity_tracking.commands.resample_s=0.5",
                                            "bootstrap.n_resamples=500"])  # fmt: skip
    run = RunSpec(sim=SimSpec(threads=1))
    segments = {}
    for policy in ("builtin:hold_current", "builtin:zero_action"):
        rows = run_protocol(p, policy, run).tables["segments"].rows
        segments[policy] = {
            (r["env"], r["segment"]): (r["cmd_vx_mps"], r["cmd_vy_mps"], r["cmd_wz_radps"]) for r in rows
        }
    a, b = segments.values()
    common = a.keys() & b.keys()
    assert len(common) >= 8 and a.keys() != b.keys()  # the policies fall at different segments
    assert all(a[k] == b[k] for k in common)
