"""Ranking with confidence intervals: entries whose 95% intervals overlap share a rank.

Each entry is an interval [ci_low, ci_high] of the board's primary metric (a
point when the result has no interval). Overlap is made transitive: entries
are grouped into the connected components of the overlap graph, so any two
entries whose intervals overlap always share a rank, and a group's members are
statistically indistinguishable from their neighbours. Groups are ordered by
their best value; ranks are competition ranks (1, 1, 3, ...). Entries without a
value come last, unranked.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from hmpzoo.eval.results import Aggregate
from hmpzoo.leaderboard.entry import Entry


@dataclass(frozen=True)
class Ranked:
    """An entry's place: rank (None when it has no value), its primary aggregate and interval."""

    rank: int | None
    path: Path
    entry: Entry
    aggregate: Aggregate
    low: float | None
    high: float | None

    @property
    def verified(self) -> bool:
        return self.entry.verification is not None


def interval(a: Aggregate) -> tuple[float | None, float | None]:
    """(low, high) of an aggregate: its CI when it has one, else the point value."""
    if a.value is None:
        return None, None
    lo = a.ci_low if a.ci_low is not None else a.value
    hi = a.ci_high if a.ci_high is not None else a.value
    return min(lo, a.value), max(hi, a.value)


def overlap(a: tuple[float, float], b: tuple[float, float]) -> bool:
    """Closed intervals share a point."""
    return a[0] <= b[1] and b[0] <= a[1]


def rank_entries(entries: dict[Path, Entry], primary: str) -> list[Ranked]:
    """Rank entries on aggregate `primary` (its direction says which way is better)."""
    rows = [(p, e, e.result.aggregate(primary)) for p, e in entries.items()]
    directions = {a.direction for _, _, a in rows}
    if len(directions) > 1:
        raise ValueError(f"entries disagree on the direction of {primary!r}: {sorted(directions)}")
    lower = (directions.pop() if directions else "lower") != "higher"
    valued = [(p, e, a) for p, e, a in rows if a.value is not None]
    missing = [(p, e, a) for p, e, a in rows if a.value is None]
    sign = 1.0 if lower else -1.0
    valued.sort(key=lambda r: (sign * r[2].value, r[1].id))
    ivs = [interval(a) for _, _, a in valued]

    parent = list(range(len(valued)))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i in range(len(valued)):
        for j in range(i + 1, len(valued)):
            if overlap(ivs[i], ivs[j]):  # type: ignore[arg-type]
                parent[find(j)] = find(i)
    groups: dict[int, list[int]] = {}
    for i in range(len(valued)):
        groups.setdefault(find(i), []).append(i)
    ordered = sorted(groups.values(), key=lambda g: min(g))  # valued is sorted best first
    out: list[Ranked] = []
    place = 1
    for g in ordered:
        for i in sorted(g):
            p, e, a = valued[i]
            out.append(Ranked(place, p, e, a, *ivs[i]))
        place += len(g)
    for p, e, a in sorted(missing, key=lambda r: r[1].id):
        out.append(Ranked(None, p, e, a, None, None))
    return out
