"""Small-sample statistics for comparing two sets of runs: a bootstrap CI of the mean, a
two-sided Mann-Whitney U test with a common-language effect size, and a plain sentence.

The CI is `scipy.stats.bootstrap`'s percentile interval; it under-covers for very few
values (for n = 3 it is the sample's range, which holds a symmetric population's mean 75 % of
the time), so read it as a description of the spread, not a guarantee. The test is
`scipy.stats.mannwhitneyu`: exact without ties, and with ties exact over every split of the
pooled values (`scipy.stats.PermutationMethod` with all permutations).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from scipy import stats as sst

# Largest number of splits of the pooled values enumerated for an exact permutation test with ties.
_MAX_PARTITIONS = 10_000


def _clean(x: Any) -> tuple[np.ndarray, int]:
    """x as a 1-D float array without NaNs, and how many NaNs were dropped."""
    arr = np.asarray(x, float).ravel()
    nan = np.isnan(arr)
    return arr[~nan], int(nan.sum())


def mean_ci(x: Any, *, confidence: float = 0.95, n_resamples: int = 10_000,
            seed: int = 0) -> dict[str, Any]:
    """Mean with a seeded percentile-bootstrap CI; keys mean, lo, hi, n, n_nan, method."""
    v, n_nan = _clean(x)
    n = len(v)
    out = {"n": n, "n_nan": n_nan, "confidence": confidence}
    if n == 0:
        return out | {"mean": math.nan, "lo": math.nan, "hi": math.nan,
                      "method": "none: no values"}
    mean = float(v.mean())
    if n == 1:
        return out | {"mean": mean, "lo": mean, "hi": mean,
                      "method": "none: a single value has no interval"}
    # one batch: the resamples are rng.integers(0, n, (n_resamples, n)), as before scipy
    res = sst.bootstrap((v,), np.mean, confidence_level=confidence, n_resamples=n_resamples,
                        method="percentile", rng=np.random.default_rng(seed), vectorized=True)
    lo, hi = res.confidence_interval
    return out | {"mean": mean, "lo": float(lo), "hi": float(hi),
                  "method": f"percentile bootstrap ({n_resamples} resamples, seed {seed})"}


def prob_greater(a: Any, b: Any) -> float:
    """Common-language effect size P(A > B) + P(A = B) / 2 over all pairs (NaN if empty)."""
    a, _ = _clean(a)
    b, _ = _clean(b)
    if not len(a) or not len(b):
        return math.nan
    d = a[:, None] - b[None, :]
    return float(np.mean(d > 0) + 0.5 * np.mean(d == 0))


def min_p_value(n_a: int, n_b: int) -> float:
    """Smallest two-sided Mann-Whitney p any data can give with these group sizes (no ties)."""
    if n_a < 1 or n_b < 1:
        return 1.0
    return min(1.0, 2.0 / math.comb(n_a + n_b, n_a))


def n_needed(alpha: float = 0.05) -> int:
    """Fewest values per group (equal groups) for which some outcome reaches p <= alpha."""
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must lie in (0, 1), got {alpha}")
    n = 1
    while min_p_value(n, n) > alpha:
        n += 1
    return n


def _one_value_p(a: np.ndarray, b: np.ndarray) -> float:
    """Exact two-sided p of U when a group holds one value: each pooled value in turn."""
    one, rest = (a, b) if len(a) == 1 else (b, a)
    ranks = sst.rankdata(np.concatenate([one, rest]))
    u = ranks - 1.0  # U of the one-value group, were it each pooled value
    return min(1.0, 2 * min(np.mean(u >= u[0]), np.mean(u <= u[0])))


def rank_test(a: Any, b: Any) -> dict[str, Any]:
    """Two-sided Mann-Whitney U test of a vs b; keys statistic (U of a), p_value, test,
    method, prob_greater (P(A > B) + ties / 2), n_a, n_b."""
    a, _ = _clean(a)
    b, _ = _clean(b)
    out = {"test": "Mann-Whitney U, two-sided", "n_a": len(a), "n_b": len(b),
           "prob_greater": prob_greater(a, b)}
    if not len(a) or not len(b):
        return out | {"statistic": math.nan, "p_value": math.nan,
                      "method": "not run: an empty group"}
    ties = len(np.unique(np.concatenate([a, b]))) < len(a) + len(b)
    partitions = math.comb(len(a) + len(b), len(a))
    if not ties and max(len(a), len(b)) <= 8:
        res = sst.mannwhitneyu(a, b, alternative="two-sided", method="exact")
        return out | {"statistic": float(res.statistic), "p_value": float(res.pvalue),
                      "method": "exact"}
    if ties and partitions <= _MAX_PARTITIONS:
        # The normal approximation is far off for tiny tied samples (3 vs 3 can reach
        # p < 0.05), so every split is enumerated: exact given the ties.
        u = prob_greater(a, b) * len(a) * len(b)
        if min(len(a), len(b)) == 1:  # scipy's permutation test wants two values a group
            p = _one_value_p(a, b)
        else:
            p = sst.mannwhitneyu(a, b, alternative="two-sided",
                                 method=sst.PermutationMethod(n_resamples=np.inf)).pvalue
        return out | {"statistic": u, "p_value": float(min(1.0, p)),
                      "method": f"exact over all {partitions} splits, with ties"}
    res = sst.mannwhitneyu(a, b, alternative="two-sided", method="asymptotic")
    return out | {"statistic": float(res.statistic), "p_value": float(min(1.0, res.pvalue)),
                  "method": "normal approximation"}


def _num(v: float) -> str:
    """A number for a sentence: 4 significant digits, thousands without e-notation."""
    if not math.isfinite(v):
        return str(v)
    if abs(v) >= 1000:
        return f"{v:,.0f}"
    return f"{v:.4g}"


def _plural(n: int, unit: str) -> str:
    return f"{n} {unit}" + ("" if n == 1 else "s")


def _describe(name: str, ci: dict[str, Any], unit: str) -> str:
    """'name M (95 % CI lo to hi, n = k units)'."""
    pct = f"{100 * ci['confidence']:g} %"
    nan = f", {ci['n_nan']} NaN dropped" if ci["n_nan"] else ""
    return (f"{name} {_num(ci['mean'])} ({pct} CI {_num(ci['lo'])} to {_num(ci['hi'])}, "
            f"n = {_plural(ci['n'], unit)}{nan})")


def _sentence(r: dict[str, Any], unit: str) -> str:
    """The plain-English verdict of a compare() result."""
    a, b, t, alpha = r["a"], r["b"], r["test"], r["alpha"]
    if math.isnan(r["difference"]):
        head = (f"No comparison of means is possible: {_describe(a['name'], a, unit)}; "
                f"{_describe(b['name'], b, unit)}.")
    elif r["higher"] is None:
        head = (f"The means are equal: {_describe(a['name'], a, unit)}; "
                f"{_describe(b['name'], b, unit)}.")
    else:
        hi, lo = (a, b) if r["higher"] == a["name"] else (b, a)
        word = "significantly higher" if r["significant"] and r["agree"] else "higher"
        head = (f"The mean of {hi['name']} is {word} than that of {lo['name']}: "
                f"{_describe(hi['name'], hi, unit)} against {_describe(lo['name'], lo, unit)}.")
    if math.isnan(t["p_value"]):
        return head + " No test was possible (an empty group)."
    sig = "significant" if r["significant"] else "not significant"
    body = (f" The difference is {sig} at α = {alpha:g} (two-sided Mann-Whitney U, "
            f"{t['method']}: p = {t['p_value']:.3g}; P({a['name']} > {b['name']}) = "
            f"{t['prob_greater']:.2f}).")
    if r["significant"] and not r["agree"]:
        body += (" The ranks favour the other set than the means do: a few extreme values "
                 "decide the means.")
    if not r["can_be_significant"]:
        body += (f" With {a['n']} vs {b['n']} {unit}s no result could be significant at "
                 f"α = {alpha:g}: even a complete separation gives p = {r['min_p_value']:.3g}. "
                 f"It takes at least {r['n_needed']} {unit}s per set before a complete "
                 f"separation can reach α = {alpha:g}, and more to detect a modest difference.")
    return head + body


def compare(name_a: str, a: Any, name_b: str, b: Any, *, alpha: float = 0.05,
            unit: str = "training seed") -> dict[str, Any]:
    """Both means with 95 % CIs, the rank test and a plain `sentence` about the difference."""
    ci_a = {"name": name_a, **mean_ci(a)}
    ci_b = {"name": name_b, **mean_ci(b)}
    test = rank_test(a, b)
    diff = ci_a["mean"] - ci_b["mean"]
    higher = None if not diff or math.isnan(diff) else (name_a if diff > 0 else name_b)
    floor = min_p_value(ci_a["n"], ci_b["n"])
    r = {"a": ci_a, "b": ci_b, "test": test, "alpha": alpha, "unit": unit,
         "difference": diff, "higher": higher,
         "significant": bool(test["p_value"] <= alpha),
         # whether the ranks point the same way as the means (P(A > B) vs 1/2)
         "agree": higher is not None and (test["prob_greater"] > 0.5) == (higher == name_a),
         "min_p_value": floor, "can_be_significant": floor <= alpha,
         "n_needed": n_needed(alpha)}
    return r | {"sentence": _sentence(r, unit)}
