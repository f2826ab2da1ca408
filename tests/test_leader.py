"""The leader (best so far) of every optimiser is the best fitness seen, at every iteration,
kept by one rule (`woa.update_leader`); the optimiser is chosen by name or by class."""

import warnings

import jax.numpy as jnp
import numpy as np
import pytest

from woa_jax import optimize, optimizers, woa
from woa_jax.space import Integer, LogUniform, SearchSpace, Uniform

SPACE = SearchSpace({"x": Uniform(-5.0, 5.0), "lr": LogUniform(1e-5, 1e-2),
                     "n": Integer(16, 512)})
N, T = 5, 6


def fitness(values):
    """A smooth bowl with NaN on a third of the box and ties (rounded values)."""
    x, lr, n = (np.asarray(values[k], np.float64) for k in ("x", "lr", "n"))
    f = np.round(-((x - 1.0) ** 2) - (np.log10(lr) + 3.0) ** 2 - ((n - 100) / 100.0) ** 2, 1)
    return np.where(x > 1.5, np.nan, f)


def jax_fitness(values):
    """The same bowl in JAX (the whole-run scan path)."""
    return -((values["x"] - 1.0) ** 2) - (jnp.log10(values["lr"]) + 3.0) ** 2


def expected_leader(positions, fitness, maximize):
    """Best so far by hand: first strictly better finite fitness (NaN never leads)."""
    best_f, best_x, fs, xs = np.nan, np.full(positions.shape[-1], 0.5, np.float32), [], []
    for x_t, f_t in zip(positions, fitness, strict=True):
        for x, f in zip(x_t, f_t, strict=True):
            if np.isfinite(f) and (np.isnan(best_f) or (f > best_f if maximize else f < best_f)):
                best_f, best_x = f, x
        fs.append(best_f)
        xs.append(best_x)
    return np.asarray(fs, np.float32), np.stack(xs)


def _check(r, maximize):
    h = r.history
    want_f, want_x = expected_leader(h.positions, h.fitness, maximize)
    np.testing.assert_array_equal(h.leader_fitness, want_f)
    np.testing.assert_array_equal(h.leader_position, want_x)
    assert r.best_fitness == float(want_f[-1])
    np.testing.assert_array_equal(r.best_position, want_x[-1])


@pytest.mark.parametrize("maximize", [True, False])
@pytest.mark.parametrize("name", optimizers.OPTIMIZERS)
def test_the_leader_is_the_best_fitness_seen_at_every_iteration(name, maximize):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = optimize(fitness, SPACE, n_whales=N, n_iterations=T, seed=1, backend="host",
                     optimizer=name, maximize=maximize)
    assert np.isnan(r.history.fitness).any()  # the NaN case is exercised
    _check(r, maximize)


@pytest.mark.parametrize("encoding", ["unit", "centred"])
def test_the_jax_path_leader_is_the_best_fitness_seen(encoding):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = optimize(jax_fitness, SPACE, n_whales=N, n_iterations=T, seed=2, backend="jax",
                     encoding=encoding)
    _check(r, True)


def test_update_leader_is_strict_and_skips_the_worst_score():
    pos, s = jnp.full(2, 0.5), jnp.asarray(jnp.inf)
    x = jnp.asarray([[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]])
    pos, s = woa.update_leader(pos, s, x, jnp.asarray([jnp.inf, jnp.inf, jnp.inf]))
    assert float(s) == np.inf and np.all(np.asarray(pos) == 0.5)  # nothing finite: no leader
    pos, s = woa.update_leader(pos, s, x, jnp.asarray([3.0, 1.0, 1.0]))
    np.testing.assert_array_equal(pos, x[1])  # the first of equal scores
    pos, s = woa.update_leader(pos, s, x[::-1], jnp.asarray([1.0, 2.0, 5.0]))
    np.testing.assert_array_equal(pos, x[1])  # a tie keeps the older leader


class Grid:
    """A user's own optimiser: the same N points of the box every iteration."""

    name = "grid"

    def __init__(self, n_dims, n_whales, n_iterations, seed, maximize=True):
        self.x = np.linspace(0.0, 1.0, n_whales * n_dims, dtype=np.float32).reshape(
            n_whales, n_dims)
        self.told = 0

    def ask(self, t):
        return self.x

    def tell(self, t, x, fitness):
        self.told += 1


def test_a_box_optimizer_class_is_a_valid_choice(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = optimize(fitness, SPACE, n_whales=N, n_iterations=3, optimizer=Grid,
                     run_dir=tmp_path)
    assert r.optimizer == "grid" and r.settings["optimizer"] == "grid"
    assert r.n_evaluations == N * 3
    _check(r, True)


def test_an_unknown_optimizer_is_refused_naming_the_parameter_and_the_choices():
    for bad in ("cmaes", 3, object, type("Woa", (Grid,), {"name": "woa"})):
        with pytest.raises(ValueError, match=r"optimizer must be one of \['woa', 'random', "
                                             r"'pso', 'tpe', 'cma_es'\]"):
            optimize(fitness, SPACE, backend="host", optimizer=bad)
    assert optimizers.lookup("pso") is optimizers.PSO and optimizers.lookup(Grid) is Grid
