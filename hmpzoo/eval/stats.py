"""Statistics for results: bootstrap confidence intervals and paired / unpaired tests.

numpy and `math` only (scipy is not a dependency). Every bootstrap draws its
resamples from `numpy.random.default_rng(seed)` with a fixed default seed, so
the same rows give the same interval on every machine: a stored result can be
checked by recomputing it. Intervals use the percentile method.

Missing values (NaN) are dropped before anything is computed; `n` counts what is left.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

DEFAULT_RESAMPLES = 10_000
DEFAULT_SEED = 0
DEFAULT_LEVEL = 0.95
_CHUNK_ELEMS = 4_000_000  # resample indices held in memory at once


@dataclass(frozen=True)
class Estimate:
    """A statistic with its bootstrap interval. std: sample std (ddof 1) of the values, NaN if n < 2."""

    value: float
    ci_low: float
    ci_high: float
    n: int
    std: float = float("nan")


@dataclass(frozen=True)
class TestResult:
    """A two-sample comparison of b against a: estimate is b - a (a mean difference)."""

    name: str
    estimate: float
    ci_low: float
    ci_high: float
    p_value: float
    statistic: float
    n: int


def _clean(x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64).reshape(-1)
    return a[~np.isnan(a)]


def _std(x: np.ndarray) -> float:
    return float(np.std(x, ddof=1)) if x.size > 1 else float("nan")


def _index_chunks(n: int, n_resamples: int, rng: np.random.Generator) -> Iterator[np.ndarray]:
    """(b, n) int arrays of resample indices, b rows at a time, n_resamples rows in all."""
    rows = max(1, _CHUNK_ELEMS // max(n, 1))
    done = 0
    while done < n_resamples:
        b = min(rows, n_resamples - done)
        yield rng.integers(0, n, size=(b, n))
        done += b


def bootstrap(
    arrays: tuple[np.ndarray, ...],
    statistic: Callable[..., np.ndarray],
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> np.ndarray:
    """Bootstrap distribution of `statistic` over rows resampled jointly from equal-length arrays.

    arrays: k arrays of shape (n,), resampled with the same indices (paired rows stay
    paired); statistic: maps k arrays of shape (b, n) to (b,) -> (n_resamples,).
    """
    n = arrays[0].shape[0]
    if any(a.shape[0] != n for a in arrays):
        raise ValueError("bootstrap arrays must have equal lengths")
    rng = np.random.default_rng(seed)
    out = [statistic(*(a[idx] for a in arrays)) for idx in _index_chunks(n, n_resamples, rng)]
    return np.concatenate(out)


def _percentile(dist: np.ndarray, level: float) -> tuple[float, float]:
    dist = dist[np.isfinite(dist)]
    if dist.size == 0:
        return float("nan"), float("nan")
    alpha = 1.0 - level
    lo, hi = np.quantile(dist, [alpha / 2.0, 1.0 - alpha / 2.0])
    return float(lo), float(hi)


def mean_ci(
    x,
    level: float = DEFAULT_LEVEL,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> Estimate:
    """Mean of x with a percentile bootstrap CI. x: (n,) values (NaN dropped)."""
    a = _clean(x)
    if a.size == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), 0)
    value = float(a.mean())
    if a.size == 1 or np.all(a == a[0]):
        return Estimate(value, value, value, int(a.size), _std(a))
    lo, hi = _percentile(bootstrap((a,), lambda s: s.mean(1), n_resamples, seed), level)
    return Estimate(value, lo, hi, int(a.size), _std(a))


def ratio_ci(
    num,
    den,
    level: float = DEFAULT_LEVEL,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> Estimate:
    """sum(num) / sum(den) with a bootstrap CI that resamples rows (num_i, den_i) together.

    For rates pooled over rollouts (falls recovered / falls, goals / seconds): each
    rollout is one unit, so correlated events inside a rollout are not counted as
    independent. num, den: (n,) (rows with a NaN in either are dropped); std is NaN.
    """
    a, b = np.asarray(num, dtype=np.float64).reshape(-1), np.asarray(den, dtype=np.float64).reshape(-1)
    if a.shape != b.shape:
        raise ValueError("ratio_ci: num and den differ in length")
    keep = ~(np.isnan(a) | np.isnan(b))
    a, b = a[keep], b[keep]
    if a.size == 0 or b.sum() == 0:
        return Estimate(float("nan"), float("nan"), float("nan"), int(a.size))
    value = float(a.sum() / b.sum())
    if a.size == 1:
        return Estimate(value, value, value, 1)

    def stat(sa: np.ndarray, sb: np.ndarray) -> np.ndarray:
        d = sb.sum(1)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(d != 0, sa.sum(1) / np.where(d != 0, d, 1.0), np.nan)

    lo, hi = _percentile(bootstrap((a, b), stat, n_resamples, seed), level)
    return Estimate(value, lo, hi, int(a.size))


# --------------------------------------------------------------------------- paired tests


def _paired(a, b) -> np.ndarray:
    x, y = np.asarray(a, dtype=np.float64).reshape(-1), np.asarray(b, dtype=np.float64).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"paired samples differ in length: {x.size} vs {y.size}")
    d = y - x
    return d[~np.isnan(d)]


def _bootstrap_p(dist: np.ndarray, null: float = 0.0) -> float:
    """Two-sided bootstrap p-value of `null` from a bootstrap distribution (percentile inversion)."""
    dist = dist[np.isfinite(dist)]
    if dist.size == 0:
        return float("nan")
    below = (np.count_nonzero(dist <= null) + 1) / (dist.size + 1)
    above = (np.count_nonzero(dist >= null) + 1) / (dist.size + 1)
    return float(min(1.0, 2.0 * min(below, above)))


def _bootstrap_result(name: str, est: float, dist: np.ndarray, level: float, n: int) -> TestResult:
    """A test result from a bootstrap distribution of the estimate: percentile CI and p-value of 0."""
    lo, hi = _percentile(dist, level)
    return TestResult(name, est, lo, hi, _bootstrap_p(dist), est, n)


def _two_seeds(seed: int) -> tuple[int, int]:
    """Two independent seeds derived from one (one bootstrap stream per unpaired sample)."""
    sa, sb = np.random.SeedSequence(seed).spawn(2)
    return int(sa.generate_state(1)[0]), int(sb.generate_state(1)[0])


def paired_bootstrap(
    a,
    b,
    level: float = DEFAULT_LEVEL,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> TestResult:
    """Paired bootstrap of the mean difference mean(b - a). a, b: (n,) paired by position."""
    d = _paired(a, b)
    if d.size == 0:
        return TestResult("paired bootstrap", *(float("nan"),) * 5, 0)
    est = float(d.mean())
    if d.size == 1 or np.all(d == d[0]):
        p = 1.0 if est == 0.0 else (float("nan") if d.size == 1 else 0.0)
        return TestResult("paired bootstrap", est, est, est, p, est, int(d.size))
    dist = bootstrap((d,), lambda s: s.mean(1), n_resamples, seed)
    return _bootstrap_result("paired bootstrap", est, dist, level, int(d.size))


def paired_ratio_bootstrap(
    a_num,
    a_den,
    b_num,
    b_den,
    level: float = DEFAULT_LEVEL,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> TestResult:
    """Paired bootstrap of sum(b_num)/sum(b_den) - sum(a_num)/sum(a_den), resampling paired rows."""
    arr = tuple(np.asarray(x, dtype=np.float64).reshape(-1) for x in (a_num, a_den, b_num, b_den))
    keep = ~np.any([np.isnan(x) for x in arr], axis=0)
    arr = tuple(x[keep] for x in arr)
    n = int(arr[0].size)
    if n == 0 or arr[1].sum() == 0 or arr[3].sum() == 0:
        return TestResult("paired bootstrap (ratio)", *(float("nan"),) * 5, n)
    est = float(arr[2].sum() / arr[3].sum() - arr[0].sum() / arr[1].sum())

    def stat(an, ad, bn, bd):
        with np.errstate(invalid="ignore", divide="ignore"):
            return bn.sum(1) / bd.sum(1) - an.sum(1) / ad.sum(1)

    dist = bootstrap(arr, stat, n_resamples, seed)
    return _bootstrap_result("paired bootstrap (ratio)", est, dist, level, n)


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks 1..n, ties given their average rank."""
    order = np.argsort(x, kind="stable")
    xs = x[order]
    ranks = np.empty(x.size, dtype=np.float64)
    i = 0
    while i < x.size:
        j = i
        while j + 1 < x.size and xs[j + 1] == xs[i]:
            j += 1
        ranks[order[i : j + 1]] = 0.5 * (i + j) + 1.0
        i = j + 1
    return ranks


def _signed_rank_exact_cdf(n: int) -> np.ndarray:
    """P(W+ <= w) for w = 0..n(n+1)/2 under H0 (no ties): counts of subset sums of 1..n / 2^n."""
    top = n * (n + 1) // 2
    counts = np.zeros(top + 1, dtype=np.float64)
    counts[0] = 1.0
    for k in range(1, n + 1):
        counts[k:] = counts[k:] + counts[:-k].copy()
    return np.cumsum(counts) / 2.0**n


def wilcoxon_signed_rank(a, b) -> TestResult:
    """Wilcoxon signed-rank test of the paired differences b - a (two-sided).

    Zero differences are dropped; ties get average ranks. Exact null
    distribution for n <= 25 without ties, else the normal approximation with
    tie correction and a 0.5 continuity correction. statistic: W+ (sum of the
    ranks of positive differences); estimate and CI: the mean difference (CI not
    computed here, NaN).
    """
    d = _paired(a, b)
    est = float(d.mean()) if d.size else float("nan")
    d = d[d != 0]
    n = int(d.size)
    if n == 0:
        return TestResult("Wilcoxon signed-rank", est, float("nan"), float("nan"), 1.0, 0.0, 0)
    r = _ranks(np.abs(d))
    w = float(r[d > 0].sum())
    ties = np.unique(np.abs(d), return_counts=True)[1]
    if n <= 25 and np.all(ties == 1):
        cdf = _signed_rank_exact_cdf(n)
        wi = int(round(w))
        lower = cdf[wi]
        upper = 1.0 - (cdf[wi - 1] if wi > 0 else 0.0)
        p = min(1.0, 2.0 * min(lower, upper))
    else:
        mu = n * (n + 1) / 4.0
        var = n * (n + 1) * (2 * n + 1) / 24.0 - float(np.sum(ties**3 - ties)) / 48.0
        if var <= 0:
            p = 1.0
        else:
            z = (abs(w - mu) - 0.5) / math.sqrt(var)
            p = min(1.0, math.erfc(max(z, 0.0) / math.sqrt(2.0)))
    return TestResult("Wilcoxon signed-rank", est, float("nan"), float("nan"), float(p), w, n)


# --------------------------------------------------------------------------- t tests


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction of the incomplete beta function (modified Lentz)."""
    tiny, eps = 1e-300, 1e-15
    qab, qap, qam = a + b, a + 1.0, a - 1.0
    c, d = 1.0, 1.0 - qab * x / qap
    d = 1.0 / (d if abs(d) > tiny else tiny)
    h = d
    for m in range(1, 10_000):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        d = 1.0 / (d if abs(d) > tiny else tiny)
        c = 1.0 + aa / c
        c = c if abs(c) > tiny else tiny
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < eps:
            break
    return h


def betainc(a: float, b: float, x: float) -> float:
    """Regularized incomplete beta function I_x(a, b), a, b > 0, x in [0, 1]."""
    if x <= 0.0:
        return 0.0
    if x >= 1.0:
        return 1.0
    ln = math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log1p(-x)
    if x < (a + 1.0) / (a + b + 2.0):
        return math.exp(ln) * _betacf(a, b, x) / a
    return 1.0 - math.exp(ln) * _betacf(b, a, 1.0 - x) / b


def student_t_sf(t: float, df: float) -> float:
    """P(T > t) for Student's t with df degrees of freedom."""
    if math.isinf(df):
        return 0.5 * math.erfc(t / math.sqrt(2.0))
    t2 = t * t
    if t2 < df:  # near 0: use 1 - x = t^2 / (df + t^2) directly, x itself would round to 1
        tail = 0.5 * (1.0 - betainc(0.5, 0.5 * df, t2 / (df + t2)))
    else:
        tail = 0.5 * betainc(0.5 * df, 0.5, df / (df + t2))
    return tail if t > 0 else 1.0 - tail


def student_t_ppf(q: float, df: float) -> float:
    """Quantile of Student's t (inverse CDF), by bisection; q in (0, 1)."""
    if not 0.0 < q < 1.0:
        raise ValueError("q must be in (0, 1)")
    lo, hi = -1.0, 1.0
    while 1.0 - student_t_sf(lo, df) > q:
        lo *= 2.0
    while 1.0 - student_t_sf(hi, df) < q:
        hi *= 2.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if 1.0 - student_t_sf(mid, df) < q:
            lo = mid
        else:
            hi = mid
        if hi - lo < 1e-12 * max(1.0, abs(mid)):
            break
    return 0.5 * (lo + hi)


def _t_result(name: str, est: float, se: float, df: float, n: int, level: float) -> TestResult:
    if se == 0.0 or not math.isfinite(se):
        p = 1.0 if est == 0.0 else 0.0
        return TestResult(name, est, est, est, p if math.isfinite(se) else float("nan"), float("nan"), n)
    t = est / se
    p = min(1.0, 2.0 * student_t_sf(abs(t), df))
    h = student_t_ppf(0.5 + level / 2.0, df) * se
    return TestResult(name, est, est - h, est + h, p, t, n)


def paired_t_test(a, b, level: float = DEFAULT_LEVEL) -> TestResult:
    """Paired t-test of mean(b - a) = 0 (two-sided) with a t-based CI. a, b: (n,) paired."""
    d = _paired(a, b)
    n = int(d.size)
    if n < 2:
        return TestResult("paired t-test", float(d.mean()) if n else float("nan"), *(float("nan"),) * 4, n)
    return _t_result("paired t-test", float(d.mean()), _std(d) / math.sqrt(n), n - 1, n, level)


def welch_t_test(a, b, level: float = DEFAULT_LEVEL) -> TestResult:
    """Welch's unequal-variance t-test of mean(b) - mean(a) = 0 (two-sided). n: n_a + n_b."""
    x, y = _clean(a), _clean(b)
    n = int(x.size + y.size)
    if x.size < 2 or y.size < 2:
        est = float(y.mean() - x.mean()) if x.size and y.size else float("nan")
        return TestResult("Welch t-test", est, *(float("nan"),) * 4, n)
    vx, vy = x.var(ddof=1) / x.size, y.var(ddof=1) / y.size
    se = math.sqrt(vx + vy)
    df = (vx + vy) ** 2 / (vx**2 / (x.size - 1) + vy**2 / (y.size - 1)) if se > 0 else float("inf")
    return _t_result("Welch t-test", float(y.mean() - x.mean()), se, df, n, level)


def unpaired_bootstrap(
    a,
    b,
    level: float = DEFAULT_LEVEL,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> TestResult:
    """Bootstrap of mean(b) - mean(a), resampling each sample on its own (independent streams)."""
    x, y = _clean(a), _clean(b)
    n = int(x.size + y.size)
    if x.size == 0 or y.size == 0:
        return TestResult("bootstrap (unpaired)", *(float("nan"),) * 5, n)
    est = float(y.mean() - x.mean())
    seed_a, seed_b = _two_seeds(seed)
    da = bootstrap((x,), lambda s: s.mean(1), n_resamples, seed_a)
    db = bootstrap((y,), lambda s: s.mean(1), n_resamples, seed_b)
    dist = db - da
    return _bootstrap_result("bootstrap (unpaired)", est, dist, level, n)


def unpaired_ratio_bootstrap(
    a_num,
    a_den,
    b_num,
    b_den,
    level: float = DEFAULT_LEVEL,
    n_resamples: int = DEFAULT_RESAMPLES,
    seed: int = DEFAULT_SEED,
) -> TestResult:
    """Bootstrap of sum(b_num)/sum(b_den) - sum(a_num)/sum(a_den), each sample's rows resampled on their own."""

    def clean(num, den):
        x, y = np.asarray(num, dtype=np.float64).reshape(-1), np.asarray(den, dtype=np.float64).reshape(-1)
        keep = ~(np.isnan(x) | np.isnan(y))
        return x[keep], y[keep]

    (an, ad), (bn, bd) = clean(a_num, a_den), clean(b_num, b_den)
    n = int(an.size + bn.size)
    if an.size == 0 or bn.size == 0 or ad.sum() == 0 or bd.sum() == 0:
        return TestResult("bootstrap (unpaired ratio)", *(float("nan"),) * 5, n)
    est = float(bn.sum() / bd.sum() - an.sum() / ad.sum())

    def stat(sn, sd):
        with np.errstate(invalid="ignore", divide="ignore"):
            return sn.sum(1) / sd.sum(1)

    seed_a, seed_b = _two_seeds(seed)
    da = bootstrap((an, ad), stat, n_resamples, seed_a)
    db = bootstrap((bn, bd), stat, n_resamples, seed_b)
    dist = db - da
    return _bootstrap_result("bootstrap (unpaired ratio)", est, dist, level, n)
