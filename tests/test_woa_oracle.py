"""The JAX WOA against an independent NumPy loop oracle: rank tests over seeds."""

import functools

import jax
import numpy as np
import pytest
from scipy import stats

from tests.woa_oracle import woa_numpy
from woa_jax import testfunctions, woa
from woa_jax.search import make_run

N_SEEDS, N_WHALES, N_ITER = 30, 12, 30
CHECK_AT = (9, N_ITER - 1)  # leader score after these iterations

NUMPY_FUNCTIONS = {  # written again in NumPy, independent of woa_jax.testfunctions
    "F1": lambda x: np.sum(x**2),
    "F5": lambda x: np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (x[:-1] - 1.0) ** 2),
    "F9": lambda x: np.sum(x**2 - 10.0 * np.cos(2.0 * np.pi * x)) + 10.0 * x.size,
    "F10": lambda x: (-20.0 * np.exp(-0.2 * np.sqrt(np.mean(x**2)))
                      - np.exp(np.mean(np.cos(2.0 * np.pi * x))) + 20.0 + np.e),
}


@functools.cache
def _jax_curves(name, variant="reference"):
    tf = testfunctions.get(name)
    params = woa.make_params(tf.lower, tf.upper, n_whales=N_WHALES, n_iterations=N_ITER,
                             variant=variant)
    keys = jax.random.split(jax.random.PRNGKey(2024), N_SEEDS)
    _, trace = jax.jit(jax.vmap(make_run(tf.fn, params)))(keys)
    return np.asarray(trace.leader_score, np.float64)  # [S, T]


def _oracle_curves(name, **kw):
    tf = testfunctions.get(name)
    lb, ub = np.array(tf.lower), np.array(tf.upper)
    return np.stack([
        woa_numpy(NUMPY_FUNCTIONS[name], lb, ub, N_WHALES, N_ITER, np.random.default_rng(s),
                  **kw)[2]
        for s in range(N_SEEDS)
    ])


def _p_values(a, b):
    out = []
    for t in CHECK_AT:
        out.append(stats.mannwhitneyu(a[:, t], b[:, t]).pvalue)
        out.append(stats.ks_2samp(a[:, t], b[:, t]).pvalue)
    return np.array(out)


@pytest.fixture(scope="module")
def oracle():
    return {name: _oracle_curves(name) for name in NUMPY_FUNCTIONS}


def test_numpy_functions_match_testfunctions():
    x = np.random.default_rng(0).uniform(-3, 3, (5, 30))
    for name, f in NUMPY_FUNCTIONS.items():
        want = [f(row) for row in x]
        got = np.asarray(testfunctions.get(name)(x.astype(np.float32)))
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-4)


@pytest.mark.parametrize("name", list(NUMPY_FUNCTIONS))
def test_distributions_agree_with_oracle(name, oracle):
    p = _p_values(_jax_curves(name), oracle[name])
    assert p.min() > 0.01, f"{name}: Mann-Whitney / KS p-values {p}"


@pytest.mark.parametrize("name", ["F1"])
def test_rank_test_rejects_other_variant(name, oracle):
    # the same test tells the per-dimension reading apart from the reference semantics
    p = _p_values(_jax_curves(name, "per_dimension"), oracle[name])
    assert p.max() < 1e-4, f"{name}: p-values {p}"


def test_in_place_sweep_of_reference_code_agrees_too():
    # the reference code moves whales in place; the vectorised snapshot update matches it
    p = _p_values(_jax_curves("F9"), _oracle_curves("F9", inplace=True))
    assert p.min() > 0.01, p
