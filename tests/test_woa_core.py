"""WOA semantics: schedules, coefficient ranges, clipping, leader, branches, NaN handling."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from woa_jax import woa
from woa_jax.search import make_run


def _run_branches(params, fitness, key):
    """Scan ask/tell collecting (branch, positions, leader_score) per iteration."""

    def body(state, k):
        k_ask, k_tell = jax.random.split(k)
        x, state = woa.ask(k_ask, state, params)
        state = woa.tell(k_tell, x, fitness(x), state, params)
        return state, (state.branch, x, state.leader_score)

    k_init, k_loop = jax.random.split(key)
    state = woa.init(k_init, params)
    keys = jax.random.split(k_loop, params.n_iterations)
    return jax.jit(lambda s, ks: jax.lax.scan(body, s, ks))(state, keys)


def test_a_schedule_linear_from_2_towards_0():
    t = np.arange(10)
    a = woa.a_schedule(t, 10)
    np.testing.assert_allclose(a, 2.0 - 0.2 * t)
    assert a[0] == 2.0 and a[-1] == pytest.approx(0.2)
    np.testing.assert_allclose(np.diff(a), -0.2)
    a2 = woa.a2_schedule(t, 10)
    assert a2[0] == -1.0 and a2[-1] == pytest.approx(-1.9)


@pytest.mark.parametrize("per_dimension", [False, True])
def test_coefficient_ranges(per_dimension):
    keys = jax.random.split(jax.random.PRNGKey(0), 20000)
    a, a2 = 1.5, -1.7
    draw = jax.jit(jax.vmap(lambda k: woa.draw_coefficients(k, a, a2, 3, 5, per_dimension)))
    big_a, big_c, l, p, idx = (np.asarray(v) for v in draw(keys))
    assert big_a.shape == ((20000, 3) if per_dimension else (20000,))
    assert big_a.min() >= -a and big_a.max() <= a
    assert big_a.min() < -0.99 * a and big_a.max() > 0.99 * a
    assert big_c.min() >= 0 and big_c.max() <= 2 and big_c.max() > 1.99
    # l = (a2 - 1) * rand + 1 lies in (a2, 1], spread uniformly
    assert l.min() > a2 and l.max() <= 1.0
    assert l.min() < a2 + 0.01 and l.max() > 0.99
    assert abs(l.mean() - (a2 + 1) / 2) < 0.02
    assert 0 <= p.min() and p.max() < 1 and abs((p < 0.5).mean() - 0.5) < 0.02
    assert idx.shape == (20000, 3)
    np.testing.assert_allclose(np.bincount(idx.ravel(), minlength=5) / idx.size, 0.2, atol=0.01)
    if per_dimension:
        assert (idx == idx[:, :1]).all()  # one random whale per whale
    else:
        assert (idx != idx[:, :1]).any(axis=1).mean() > 0.9  # one per dimension


def test_clipping_to_bounds():
    params = woa.make_params([-1.0, 2.0], [3.0, 2.5], n_whales=16, n_iterations=30)
    _, (_, x, _) = _run_branches(params, lambda x: -jnp.sum(x, -1), jax.random.PRNGKey(1))
    x = np.asarray(x)
    assert (x >= np.array([-1.0, 2.0])).all() and (x <= np.array([3.0, 2.5])).all()
    # the clip is active (unclipped moves overshoot the box on this fitness)
    assert (x[..., 0] == 3.0).any() and (x[..., 1] == 2.5).any()


@pytest.mark.parametrize("maximize", [False, True])
def test_leader_monotone_and_best_ever(maximize):
    params = woa.make_params(-np.ones(4), np.ones(4), n_whales=6, n_iterations=25,
                             maximize=maximize)
    sign = -1.0 if maximize else 1.0

    def fitness(x):
        f = sign * jnp.sum((x - 0.3) ** 2, -1)
        return f.at[0].set(jnp.nan).at[1].set(-sign * jnp.inf)  # invalid ones: never leaders

    run = jax.jit(make_run(fitness, params))
    state, trace = run(jax.random.PRNGKey(3))
    lead = np.asarray(trace.leader_score)
    assert np.isfinite(lead).all()
    assert (np.diff(lead) <= 0).all()
    assert np.diff(lead).min() < 0  # it does improve
    score = sign * np.asarray(trace.fitness, np.float64)
    score[~np.isfinite(score)] = np.inf
    np.testing.assert_allclose(lead, np.minimum.accumulate(score.min(axis=1)), rtol=1e-6)
    # the leader position is an evaluated position with that score
    t_best = int(np.argmin(score.min(axis=1)))
    w_best = int(np.argmin(score[t_best]))
    np.testing.assert_array_equal(np.asarray(state.leader_position),
                                  np.asarray(trace.positions)[t_best, w_best])


def test_all_invalid_fitness_keeps_no_leader():
    params = woa.make_params(np.zeros(2), np.ones(2), n_whales=4, n_iterations=3)
    state, trace = jax.jit(make_run(lambda x: jnp.full(4, jnp.nan), params))(
        jax.random.PRNGKey(0))
    assert np.isinf(np.asarray(trace.leader_score)).all()
    assert np.isnan(float(woa.from_score(state.leader_score, False)))


def test_evaluation_count():
    calls = []

    def fitness(x):
        calls.append(x.shape)
        return jnp.sum(x, -1)

    params = woa.make_params(np.zeros(3), np.ones(3), n_whales=5, n_iterations=7)
    state, trace = jax.jit(make_run(fitness, params))(jax.random.PRNGKey(0))
    assert calls == [(5, 3)]  # traced once inside the scan
    assert int(state.n_evaluations) == 7 * 5
    assert int(state.iteration) == 7
    assert trace.fitness.shape == (7, 5)


def test_exploration_only_while_a_above_1_with_theoretical_share():
    t_max, n = 200, 400
    params = woa.make_params(np.zeros(1), np.ones(1), n_whales=n, n_iterations=t_max)
    _, (branch, _, _) = _run_branches(params, lambda x: x[:, 0], jax.random.PRNGKey(7))
    branch = np.asarray(branch)[:, :, 0]  # [T, N]; iteration t's ask used a(t - 1)
    assert (branch[0] == -1).all()
    a_used = woa.a_schedule(np.arange(t_max - 1), t_max)
    explore = (branch[1:] == woa.EXPLORE).sum(axis=1)
    assert explore[a_used <= 1.0].sum() == 0
    assert (explore[a_used > 1.2] > 0).all()
    shrink = (branch[1:] != woa.SPIRAL).sum()
    share = (branch[1:] == woa.EXPLORE).sum() / shrink
    assert abs(share - (0.5 - math.log(2) / 2)) < 0.01
    assert abs((branch[1:] == woa.SPIRAL).mean() - 0.5) < 0.01


def test_reference_draws_random_whale_per_dimension():
    # population: whale k sits at (k + 1) / 8 in every dimension; the moving whale at 0, so
    # an exploring move gives new_j = xr_j (1 - A C) and reveals which whale dimension j used
    params = woa.make_params(np.zeros(64), np.ones(64), n_whales=8, n_iterations=2)
    pop = jnp.tile((jnp.arange(8.0)[:, None] + 1.0) / 8.0, (1, 64))

    @jax.jit
    def probe(k):
        coef = woa.draw_coefficients(k, 2.0, -1.0, 64, 8, False)
        return coef, woa.move_whale(k, jnp.zeros(64), pop, pop[0], 2.0, -1.0, params)

    found = 0
    for k in jax.random.split(jax.random.PRNGKey(1), 40):
        (big_a, big_c, _, p, idx), (new, branch) = probe(k)
        big_a, big_c = float(big_a), float(big_c)
        if not (p < 0.5 and abs(big_a) >= 1 and abs(1 - big_a * big_c) > 0.1):
            continue
        assert (np.asarray(branch) == woa.EXPLORE).all()
        whale = np.round(np.asarray(new) / (1.0 - big_a * big_c) * 8.0 - 1.0).astype(int)
        np.testing.assert_array_equal(whale, np.asarray(idx))
        assert len(set(whale)) > 3
        found += 1
    assert found >= 3


def _first_move_branches(params, key):
    """Branches of the move after iteration 0 (a = 2), jitted once."""

    @jax.jit
    def go(key):
        k_init, k_ask = jax.random.split(key)
        state = woa.init(k_init, params)
        x, state = woa.ask(k_ask, state, params)
        state = woa.tell(k_ask, x, jnp.sum(x, -1), state, params)
        return woa.ask(k_ask, state, params)[1].branch

    return np.asarray(go(key))


def test_per_dimension_variant_mixes_branches():
    kw = dict(n_whales=64, n_iterations=3)
    b = _first_move_branches(woa.make_params(np.zeros(32), np.ones(32), variant="per_dimension",
                                             **kw), jax.random.PRNGKey(2))
    shrinking = (b != woa.SPIRAL).all(axis=1)
    mixed = [(row == woa.EXPLORE).any() and (row == woa.ENCIRCLE).any() for row in b[shrinking]]
    assert any(mixed)
    b_ref = _first_move_branches(woa.make_params(np.zeros(32), np.ones(32), **kw),
                                 jax.random.PRNGKey(2))
    assert all(len(np.unique(row)) == 1 for row in b_ref)
    assert (b_ref == woa.EXPLORE).any() and (b_ref == woa.ENCIRCLE).any()


def test_same_key_same_run_other_key_other_run():
    params = woa.make_params(-np.ones(3), np.ones(3), n_whales=5, n_iterations=10)
    run = jax.jit(make_run(lambda x: jnp.sum(x**2, -1), params))
    _, t1 = run(jax.random.PRNGKey(5))
    _, t2 = run(jax.random.PRNGKey(5))
    _, t3 = run(jax.random.PRNGKey(6))
    np.testing.assert_array_equal(np.asarray(t1.positions), np.asarray(t2.positions))
    assert not np.array_equal(np.asarray(t1.positions), np.asarray(t3.positions))


def test_vmap_over_seeds_equals_single_runs():
    params = woa.make_params(-np.ones(3), np.ones(3), n_whales=5, n_iterations=10)
    run = make_run(lambda x: jnp.sum(x**2, -1), params)
    keys = jax.random.split(jax.random.PRNGKey(0), 4)
    _, batched = jax.jit(jax.vmap(run))(keys)
    _, single = jax.jit(run)(keys[2])
    np.testing.assert_allclose(np.asarray(batched.leader_score[2]),
                               np.asarray(single.leader_score), rtol=1e-6)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"variant": "vector"}, "variant"),
        ({"n_whales": 0}, "n_whales"),
        ({"n_iterations": 0}, "n_iterations"),
    ],
)
def test_bad_params(kwargs, match):
    with pytest.raises(ValueError, match=match):
        woa.make_params(np.zeros(2), np.ones(2), **kwargs)
