"""Bootstrap intervals and tests: coverage, determinism, known shifts, exact small cases."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hmpzoo.eval import stats


def test_mean_ci_is_deterministic_and_brackets_the_mean():
    x = np.random.default_rng(3).normal(2.0, 1.0, 200)
    a, b = stats.mean_ci(x), stats.mean_ci(x)
    assert a == b
    assert a.ci_low < a.value < a.ci_high
    assert a.value == pytest.approx(x.mean())
    assert a.std == pytest.approx(x.std(ddof=1))
    assert a.n == 200
    # a different seed gives a (slightly) different interval
    c = stats.mean_ci(x, seed=1)
    assert c.ci_low != a.ci_low and abs(c.ci_low - a.ci_low) < 0.05
    # close to the normal-theory interval
    se = x.std(ddof=1) / math.sqrt(x.size)
    assert a.ci_low == pytest.approx(x.mean() - 1.96 * se, abs=0.3 * se)
    assert a.ci_high == pytest.approx(x.mean() + 1.96 * se, abs=0.3 * se)


def test_mean_ci_covers_the_true_mean_about_95_percent():
    rng = np.random.default_rng(7)
    trials, true = 200, 1.5
    hits = 0
    for _ in range(trials):
        x = rng.exponential(true, 60)  # skewed
        e = stats.mean_ci(x, n_resamples=1000)
        hits += e.ci_low <= true <= e.ci_high
    assert 0.88 <= hits / trials <= 0.99


def test_mean_ci_edge_cases():
    e = stats.mean_ci([np.nan, 3.0, np.nan])
    assert (e.value, e.ci_low, e.ci_high, e.n) == (3.0, 3.0, 3.0, 1)
    e = stats.mean_ci([])
    assert e.n == 0 and math.isnan(e.value)
    e = stats.mean_ci([2.0] * 10)
    assert (e.ci_low, e.ci_high) == (2.0, 2.0)


def test_ratio_ci_resamples_rows_together():
    rng = np.random.default_rng(0)
    den = rng.integers(1, 6, 300).astype(float)
    num = rng.binomial(den.astype(int), 0.9).astype(float)
    e = stats.ratio_ci(num, den)
    assert e.value == pytest.approx(num.sum() / den.sum())
    assert e.ci_low < e.value < e.ci_high
    assert e.ci_low > 0.85 and e.ci_high < 0.95
    assert stats.ratio_ci(num, den) == e
    assert math.isnan(stats.ratio_ci([1.0], [0.0]).value)


def test_paired_tests_detect_a_known_shift():
    rng = np.random.default_rng(11)
    base = rng.normal(0.0, 1.0, 80)  # large between-episode spread ...
    a = base + rng.normal(0.0, 0.05, 80)
    b = base + 0.1 + rng.normal(0.0, 0.05, 80)  # ... and a small, consistent shift
    boot = stats.paired_bootstrap(a, b)
    assert boot.estimate == pytest.approx(np.mean(b - a))
    assert boot.ci_low > 0.05 and boot.ci_high < 0.15
    assert boot.p_value < 0.01
    assert stats.wilcoxon_signed_rank(a, b).p_value < 1e-6
    assert stats.paired_t_test(a, b).p_value < 1e-6
    # unpaired, the same shift is lost in the spread
    assert stats.welch_t_test(a, b).p_value > 0.05
    assert stats.unpaired_bootstrap(a, b).p_value > 0.05


def test_paired_tests_no_shift():
    rng = np.random.default_rng(5)
    a = rng.normal(0, 1, 100)
    b = a + rng.normal(0, 0.1, 100)
    assert stats.paired_bootstrap(a, b).p_value > 0.05
    assert stats.wilcoxon_signed_rank(a, b).p_value > 0.05
    assert stats.paired_t_test(a, b).p_value > 0.05


def test_wilcoxon_exact_small_sample():
    # 5 positive differences: W+ = 15, P(W+ >= 15) = 1/32, two-sided p = 1/16
    r = stats.wilcoxon_signed_rank(np.zeros(5), np.array([1.0, 2.0, 3.0, 4.0, 5.0]))
    assert r.statistic == 15.0 and r.p_value == pytest.approx(1 / 16)
    # zeros are dropped
    r = stats.wilcoxon_signed_rank(np.zeros(6), np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]))
    assert r.n == 5 and r.p_value == pytest.approx(1 / 16)
    # n = 10, differences -1, +2..+10: W+ = 54, P(W+ >= 54) = P(W+ <= 1) = 2/1024
    r = stats.wilcoxon_signed_rank(np.zeros(10), np.array([-1.0, *range(2, 11)]))
    assert r.p_value == pytest.approx(4 / 1024)


def test_student_t_against_closed_forms():
    for t in (0.3, 1.0, 2.5, 10.0):
        assert stats.student_t_sf(t, 1) == pytest.approx(0.5 - math.atan(t) / math.pi, rel=1e-10)
        assert stats.student_t_sf(t, 2) == pytest.approx(0.5 - t / (2 * math.sqrt(t * t + 2)), rel=1e-10)
    assert stats.student_t_sf(-1.0, 1) == pytest.approx(0.75)
    assert stats.student_t_sf(1.96, math.inf) == pytest.approx(0.025, abs=1e-4)
    assert stats.student_t_ppf(0.975, 10) == pytest.approx(2.228139, abs=1e-5)
    assert stats.student_t_ppf(0.5, 7) == pytest.approx(0.0, abs=1e-9)
    # t = 2 with 10 df: two-sided p = 0.07339 (tables)
    assert 2 * stats.student_t_sf(2.0, 10) == pytest.approx(0.073388, abs=1e-5)


def test_welch_known_case():
    a = np.array([27.5, 21.0, 19.0, 23.6, 17.0, 17.9, 16.9, 20.1, 21.9, 22.6, 23.1, 19.6, 19.0, 21.7, 21.4])
    b = np.array([27.1, 22.0, 20.8, 23.4, 23.4, 23.5, 25.8, 22.0, 24.8, 20.2, 21.9, 22.1, 22.9, 20.5, 24.4])
    r = stats.welch_t_test(a, b)
    # Welch's t-test on these samples (Wikipedia example 1): t = 2.46 (b - a), df ~ 27, p ~ 0.021
    assert r.statistic == pytest.approx(2.46, abs=0.01)
    assert r.p_value == pytest.approx(0.021, abs=0.002)
    assert r.ci_low < r.estimate < r.ci_high


def test_ratio_tests():
    rng = np.random.default_rng(2)
    den = rng.integers(1, 5, 200).astype(float)
    a = rng.binomial(den.astype(int), 0.6).astype(float)
    b = rng.binomial(den.astype(int), 0.9).astype(float)
    p = stats.paired_ratio_bootstrap(a, den, b, den)
    assert p.estimate == pytest.approx(b.sum() / den.sum() - a.sum() / den.sum())
    assert p.ci_low > 0.2 and p.p_value < 0.01
    u = stats.unpaired_ratio_bootstrap(a, den, b, den)
    assert u.estimate == pytest.approx(p.estimate) and u.ci_low > 0.2
