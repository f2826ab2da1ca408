"""woa_jax.experiment.stats on synthetic data with known answers."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats as sst

from woa_jax.experiment import stats


def test_fully_separated_3_vs_3_exact():
    t = stats.rank_test([4.0, 5.0, 6.0], [1.0, 2.0, 3.0])
    assert t["method"] == "exact"
    assert t["p_value"] == pytest.approx(0.1)  # 2 of the C(6, 3) = 20 partitions
    assert t["prob_greater"] == 1.0 and t["statistic"] == 9.0


def test_identical_samples():
    t = stats.rank_test([1.0, 2.0, 3.0, 7.0], [1.0, 2.0, 3.0, 7.0])
    assert t["p_value"] == pytest.approx(1.0)
    assert t["prob_greater"] == 0.5


def test_ties_in_tiny_groups_are_tested_exactly():
    # the normal approximation gives p ~ 0.047 here; no 3 vs 3 outcome can go below 0.1
    assert sst.mannwhitneyu([1, 1, 1], [2, 2, 2], method="asymptotic").pvalue < 0.05
    t = stats.rank_test([1.0, 1.0, 1.0], [2.0, 2.0, 2.0])
    assert t["p_value"] == pytest.approx(0.1) and t["prob_greater"] == 0.0
    assert "20 splits" in t["method"]


@pytest.mark.parametrize("a, b", [([1.0, 1.0, 2.0], [2.0, 3.0, 3.0, 1.0]),
                                  ([0.0, 0.0], [0.0, 1.0, 1.0]), ([5.0, 5.0], [5.0, 5.0])])
def test_tied_exact_p_matches_scipy_permutation(a, b):
    want = sst.mannwhitneyu(a, b, method=sst.PermutationMethod(n_resamples=10_000)).pvalue
    assert stats.rank_test(a, b)["p_value"] == pytest.approx(want)


def test_one_vs_one_tie():  # the smoke preset's single seed per set, both scoring the same
    t = stats.rank_test([3.0], [3.0])
    assert (t["p_value"], t["prob_greater"], t["statistic"]) == (1.0, 0.5, 0.5)


def test_prob_greater_is_u_over_pairs():
    rng = np.random.default_rng(3)
    a, b = rng.integers(0, 5, 9).astype(float), rng.integers(0, 5, 7).astype(float)
    t = stats.rank_test(a, b)
    assert t["prob_greater"] == pytest.approx(t["statistic"] / (9 * 7))


def test_min_p_value_and_n_needed():
    assert stats.min_p_value(3, 3) == pytest.approx(0.1)
    assert stats.min_p_value(4, 4) == pytest.approx(2 / 70)
    assert stats.min_p_value(1, 1) == 1.0
    assert stats.n_needed(0.05) == 4 and stats.n_needed(0.01) == 5


def test_ci_of_large_normal_sample():
    sigma, n = 3.0, 2000
    x = np.random.default_rng(0).normal(10.0, sigma, n)
    ci = stats.mean_ci(x)
    assert ci["lo"] < 10.0 < ci["hi"] and ci["n"] == n
    assert ci["hi"] - ci["lo"] == pytest.approx(2 * 1.96 * sigma / math.sqrt(n), rel=0.15)


def test_ci_is_reproducible_by_seed():
    x = np.random.default_rng(1).normal(size=12)
    assert stats.mean_ci(x, seed=4) == stats.mean_ci(x, seed=4)
    assert stats.mean_ci(x, seed=4)["lo"] != stats.mean_ci(x, seed=5)["lo"]


def test_ci_coverage_of_small_samples():
    rng = np.random.default_rng(2)
    hits = [
        (c := stats.mean_ci(rng.normal(5.0, 2.0, 20), n_resamples=2000, seed=i))["lo"]
        <= 5.0 <= c["hi"] for i in range(200)
    ]
    assert 0.88 <= np.mean(hits) <= 0.99


def test_ci_of_3_values_is_their_range():
    # each extreme resample (all three the same value) has probability 1/27 > 2.5 %
    ci = stats.mean_ci([2.0, -1.0, 7.0])
    assert (ci["lo"], ci["hi"]) == (-1.0, 7.0)


def test_ci_degenerate_sizes_and_nans():
    one = stats.mean_ci([np.nan, 4.0, np.nan])
    assert (one["mean"], one["lo"], one["hi"], one["n"], one["n_nan"]) == (4.0, 4.0, 4.0, 1, 2)
    assert "single value" in one["method"]
    none = stats.mean_ci([])
    assert none["n"] == 0 and math.isnan(none["mean"]) and "no values" in none["method"]


def test_clear_shift_with_20_per_group_is_significant():
    rng = np.random.default_rng(5)
    r = stats.compare("tuned", rng.normal(0.0, 1.0, 20), "default", rng.normal(2.0, 1.0, 20))
    assert r["test"]["p_value"] < 0.01 and r["significant"] and r["higher"] == "default"
    s = r["sentence"]
    assert "The mean of default is significantly higher than that of tuned" in s
    assert "n = 20 training seeds" in s and "could be significant" not in s


def test_3_vs_3_says_no_result_could_be_significant():
    r = stats.compare("optimised", [9.0, 8.0, 7.0], "reference", [1.0, 2.0, 3.0], unit="seed")
    assert r["higher"] == "optimised" and not r["significant"] and not r["can_be_significant"]
    s = r["sentence"]
    assert "is higher than" in s and "not significant at α = 0.05" in s
    assert "With 3 vs 3 seeds no result could be significant" in s
    assert "p = 0.1" in s and "at least 4 seeds per set" in s
    assert "8 (95 % CI 7 to 9, n = 3 seeds)" in s


def test_compare_with_an_empty_group():
    r = stats.compare("a", [np.nan], "b", [1.0, 2.0])
    assert not r["significant"] and r["higher"] is None
    assert "No test was possible" in r["sentence"] and "1 NaN dropped" in r["sentence"]


@pytest.mark.parametrize("x, lo, hi", [
    ([8.91, 7.84, 2.89], 2.89, 8.91),
    ([9.04, 7.34, 5.79, 4.06, 9.37, 10.88, 10.4, 8.95], 6.594999999999999, 9.628843749999998),
    ([9.75, 8.96, 6.9, -1.61, 5.16, 7.05, 8.01, 3.15, 10.47, 1.04, 3.02, 7.81], 3.7549375,
     7.729166666666667),
])
def test_scipy_bootstrap_gives_the_intervals_of_the_code_before_it(x, lo, hi):
    """The values of the hand-written bootstrap (before scipy.stats.bootstrap): the same
    resamples (rng.integers(0, n, (10000, n)) of seed 0), equal to the last bits."""
    ci = stats.mean_ci(x)
    assert ci["lo"] == pytest.approx(lo, rel=1e-12) and ci["hi"] == pytest.approx(hi, rel=1e-12)


@pytest.mark.parametrize("a, b, p, u, method", [
    ([1, 2, 2, 3, 4], [2, 3, 3, 5, 6, 6], 0.12121212121212122, 6.0, "all 462 splits"),
    ([1.0, 1.0, 2.0], [2.0, 3.0, 3.0, 1.0], 0.4, 2.5, "all 35 splits"),
    ([3.0], [3.0], 1.0, 0.5, "all 2 splits"),
    ([3.0], [1.0, 3.0, 5.0], 1.0, 1.5, "all 4 splits"),
    ([1, 1, 2, 2, 3, 3, 4, 4], [2, 2, 3, 3, 4, 4, 5, 5], 0.14639909928296396, 18.0,
     "normal approximation"),
])
def test_scipy_mann_whitney_gives_the_p_values_of_the_code_before_it(a, b, p, u, method):
    """Tied samples: the exact p over every split (scipy's PermutationMethod with all
    permutations; a one-value group enumerated here) as the hand-written enumeration gave."""
    t = stats.rank_test(a, b)
    assert t["p_value"] == pytest.approx(p, rel=1e-12) and t["statistic"] == u
    assert method in t["method"]
