"""`hmpzoo leaderboard verify ENTRY`: re-run an entry's protocol on its checkpoints and compare.

Steps: fetch the policy and HMP (zoo id or pinned Hub reference; every file's
sha256 checked) and refuse if their hashes are not the entry's; load the board's
protocol spec and refuse if it is not the protocol the entry ran (its sha256);
run it with `hmpzoo.eval.runner.run_protocol` (on the entry's backend unless told
otherwise); compare every aggregate. On
agreement the entry gains a `verification` record (written atomically) and the
board shows it as re-verified; on disagreement nothing is written.

Agreement of one aggregate (old = the entry's, new = the re-run's):
|new - old| <= abs + rel * |old|, or, with `ci_overlap`, their 95% intervals
overlap (mujoco-warp on GPU is not bitwise deterministic, so a re-run there
agrees within its CI, not to the last bit).
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hmpzoo import __version__
from hmpzoo.eval.results import Aggregate, Result
from hmpzoo.leaderboard.board import board_of_entry, validate_entry
from hmpzoo.leaderboard.entry import (
    LeaderboardError,
    MetricCheck,
    Tolerance,
    Verification,
    now_utc,
    read_entry,
    write_entry,
)
from hmpzoo.leaderboard.ranking import interval, overlap
from hmpzoo.zoo import refs
from hmpzoo.zoo.manifest import ZooError

Runner = Callable[..., Result]


def agrees(old: Aggregate, new: Aggregate | None, tol: Tolerance) -> bool:
    """Whether a re-run's aggregate reproduces the entry's within `tol` (see the module docstring)."""
    if new is None:
        return False
    if old.value is None or new.value is None:
        return old.value is None and new.value is None
    if abs(new.value - old.value) <= tol.abs + tol.rel * abs(old.value):
        return True
    if tol.ci_overlap and old.ci_low is not None and new.ci_low is not None:
        return overlap(interval(old), interval(new))  # type: ignore[arg-type]
    return False


def compare(old: Result, new: Result, tol: Tolerance) -> list[MetricCheck]:
    """Every aggregate of `old`, checked against the same-named aggregate of `new`."""
    fresh = {a.name: a for a in new.aggregates}
    return [
        MetricCheck(
            name=a.name,
            entry=a.value,
            rerun=fresh[a.name].value if a.name in fresh else None,
            ok=agrees(a, fresh.get(a.name), tol),
        )
        for a in old.aggregates
    ]


def default_runner() -> Runner:
    """`hmpzoo.eval.runner.run_protocol`, or a LeaderboardError while it is not available."""
    try:
        from hmpzoo.eval.runner import run_protocol
    except ImportError as e:
        raise LeaderboardError(f"cannot verify: the protocol runner is not available ({e})") from None
    return run_protocol


def runner_kwargs(run: Runner, hmp_ref: str | None, backend: str) -> dict[str, Any]:
    """Keyword arguments for a runner beyond (protocol, policy_ref), from the parameters it declares.

    `hmp_ref=` and `backend=` when it takes them; else `run=` a RunSpec on that backend
    (the form of `hmpzoo.eval.runner.run_protocol(protocol, policy_ref, run=None)`).
    """
    params = inspect.signature(run).parameters
    kw: dict[str, Any] = {}
    if "hmp_ref" in params:
        kw["hmp_ref"] = hmp_ref
    if "backend" in params:
        kw["backend"] = backend
    elif "run" in params:
        from hmpzoo.specs.run import RunSpec

        spec = RunSpec()
        kw["run"] = spec.model_copy(update={"sim": spec.sim.model_copy(update={"backend": backend})})
    return kw


def verify(
    entry_path: str | os.PathLike[str],
    *,
    backend: str | None = None,
    runner: Runner | None = None,
    offline: bool | None = None,
    endpoint: str | None = None,
    cache_dir: str | os.PathLike[str] | None = None,
    write: bool = True,
) -> Verification:
    """Re-run the entry's protocol on its checkpoints; record and return the verification if it agrees."""
    path = Path(entry_path)
    entry = read_entry(path)
    board = board_of_entry(path)
    validate_entry(board, entry, path=path, cache_dir=cache_dir)
    protocol = board.protocol()
    if protocol is None:
        raise LeaderboardError(f"cannot verify {path}: the board's protocol {board.protocol_path()} does not exist")
    if protocol.content_hash() != entry.result.protocol.sha256:
        raise LeaderboardError(
            f"cannot verify {path}: {board.spec.protocol} has changed since the entry was run "
            f"({protocol.content_hash()[:12]} vs {entry.result.protocol.sha256[:12]})"
        )
    kw = dict(offline=offline, endpoint=endpoint, cache_dir=cache_dir)
    for what, cp in (("policy", entry.policy), ("hmp", entry.hmp)):
        if cp is None:
            continue
        try:
            folder = refs.resolve(cp.ref, **kw)
        except ZooError as e:
            raise LeaderboardError(f"cannot verify {path}: {what}: {e}") from None
        got = refs.checkpoint_hashes(folder)
        for name, digest in cp.sha256.items():
            if got.get(name) != digest:
                raise LeaderboardError(
                    f"{path}: {what} {cp.ref}: {name} has sha256 {str(got.get(name))[:16]}..., "
                    f"the entry records {digest[:16]}..."
                )
    run = runner or default_runner()
    be = backend or entry.result.provenance.backend
    new = run(protocol, entry.policy.ref, **runner_kwargs(run, entry.hmp.ref if entry.hmp else None, be))
    checks = compare(entry.result, new, board.spec.tolerance)
    bad = [c for c in checks if not c.ok]
    if bad:
        desc = ", ".join(f"{c.name} {c.entry} -> {c.rerun}" for c in bad[:4])
        raise LeaderboardError(f"{path}: the re-run disagrees on {len(bad)} of {len(checks)} aggregates: {desc}")
    v = Verification(
        verified_utc=now_utc(),
        hmpzoo_version=__version__,
        backend=new.provenance.backend,
        device=new.provenance.device,
        protocol_sha256=new.protocol.sha256,
        metrics=checks,
    )
    if write:
        write_entry(entry.model_copy(update={"verification": v}), path)
    return v
