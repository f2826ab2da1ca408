"""Shifted and rotated F1-F13: the optimum is where they say, with the base's value."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from woa_jax import testfunctions as tf

CASES = [(n, rot) for n in tf.SHIFTABLE for rot in (False, True)]


def _at(f, x, key=None):
    return float(f(jnp.asarray(x, jnp.float32), key))


@pytest.mark.parametrize("name,rotate", CASES)
def test_value_at_shifted_optimum_is_the_base_optimum(name, rotate):
    key = jax.random.PRNGKey(3)
    for seed in (0, 1):
        g = tf.shifted(name, seed, rotate=rotate)
        base = tf.get(name)
        zstar = np.full(base.dim, tf.ARGMIN.get(name, 0.0), np.float32)
        want = _at(base, zstar, key)  # F7: the same key gives the same noise
        got = _at(g, g.shift.astype(np.float32), key)
        assert got == pytest.approx(want, abs=1e-3), (name, seed)
        if not base.noisy:
            assert want == pytest.approx(base.optimum, abs=1e-6)


@pytest.mark.parametrize("name,rotate", CASES)
def test_the_shifted_optimum_is_the_minimum(name, rotate):
    g = tf.shifted(name, 0, rotate=rotate)
    rng = np.random.default_rng(0)
    lo, hi = np.asarray(g.lower), np.asarray(g.upper)
    x = rng.uniform(lo, hi, (256, g.dim)).astype(np.float32)
    near = (g.shift + rng.normal(0, 0.01, (64, g.dim)) * (hi - lo)).astype(np.float32)
    key = jax.random.PRNGKey(0)
    at_opt = _at(g, g.shift.astype(np.float32), key)
    for pts in (x, near):
        vals = np.asarray(g(jnp.asarray(pts), key))
        noise = 1.0 if g.noisy else 1e-4  # F7's uniform noise in [0, 1)
        assert np.all(vals > at_opt - noise), name


def test_the_optimum_lies_inside_the_box_and_differs_per_seed():
    a, b = tf.shifted("F9", 0), tf.shifted("F9", 1)
    lo, hi = np.asarray(a.lower), np.asarray(a.upper)
    inner = 0.1 * (hi - lo)
    for g in (a, b):
        assert np.all(g.shift >= lo + inner) and np.all(g.shift <= hi - inner)
    assert not np.allclose(a.shift, b.shift)
    np.testing.assert_array_equal(tf.shifted("F9", 0).shift, a.shift)  # seeded: reproducible


def test_rotation_is_orthogonal_and_sphere_is_rotation_invariant():
    g = tf.shifted("F1", 2)
    np.testing.assert_allclose(g.rotation @ g.rotation.T, np.eye(30), atol=1e-12)
    assert not np.allclose(g.rotation, np.eye(30))
    x = jnp.asarray(np.random.default_rng(1).uniform(-100, 100, (8, 30)), jnp.float32)
    s = tf.shifted("F1", 2, rotate=False)
    np.testing.assert_allclose(np.asarray(g(x)), np.asarray(s(x)), rtol=1e-4)
    # the rotated Rastrigin is not the shifted one: rotation changes the function
    r, u = tf.shifted("F9", 2), tf.shifted("F9", 2, rotate=False)
    assert not np.allclose(np.asarray(r(x / 20)), np.asarray(u(x / 20)), rtol=1e-2)


def test_names_and_refusals():
    assert tf.shifted("F10", 0).name == "F10-shifted-rotated"
    assert tf.shifted("F10", 0, rotate=False).name == "F10-shifted"
    with pytest.raises(ValueError, match="F8 has no shifted form"):
        tf.shifted("F8", 0)
    with pytest.raises(ValueError, match="shifted functions exist for"):
        tf.shifted("F14", 0)
