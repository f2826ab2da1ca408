"""The baselines of --optimizer (random, PSO, TPE, CMA-ES) next to WOA: budget, seeds, resume."""

import warnings

import numpy as np
import pytest

from woa_jax import optimize, optimizers
from woa_jax.space import Integer, LogUniform, SearchSpace, Uniform

SPACE = SearchSpace({"x": Uniform(-5.0, 5.0), "lr": LogUniform(1e-5, 1e-2),
                     "n": Integer(16, 512)})
ALL = optimizers.OPTIMIZERS
N, T = 6, 5


class Counting:
    """A host fitness that counts its evaluations and checks the decoded values' bounds."""

    def __init__(self, fail_at: int | None = None):
        self.calls, self.evaluations, self.fail_at = 0, 0, fail_at

    def __call__(self, values):
        if self.calls == self.fail_at:
            raise KeyboardInterrupt("killed")
        self.calls += 1
        x, lr, n = (np.asarray(values[k]) for k in ("x", "lr", "n"))
        tol = 1e-6  # decoded in float32
        assert np.all((x >= -5 - tol) & (x <= 5 + tol))
        assert np.all((lr >= 1e-5 * (1 - tol)) & (lr <= 1e-2 * (1 + tol)))
        assert np.all((n >= 16) & (n <= 512)) and n.dtype.kind == "i"
        self.evaluations += x.size
        return -((x - 1.0) ** 2) - (np.log10(lr) + 3.0) ** 2 - ((n - 100) / 100.0) ** 2


def run(name, seed=0, fitness=None, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return optimize(fitness or Counting(), SPACE, n_whales=N, n_iterations=T, seed=seed,
                        backend="host", optimizer=name, **kw)


@pytest.mark.parametrize("name", ALL)
def test_budget_and_bounds(name):
    f = Counting()
    r = run(name, fitness=f)
    assert f.evaluations == r.n_evaluations == N * T and f.calls == T
    pos = r.history.positions
    assert pos.shape == (T, N, 3) and pos.min() >= 0.0 and pos.max() <= 1.0
    # the leader is the best of everything evaluated
    assert r.best_fitness == pytest.approx(float(np.nanmax(r.history.fitness)))
    assert np.all(np.diff(r.history.leader_fitness) >= 0)


@pytest.mark.parametrize("name", ALL)
def test_same_seed_same_run_other_seed_other_run(name):
    a, b, c = run(name, seed=3), run(name, seed=3), run(name, seed=4)
    np.testing.assert_array_equal(a.history.positions, b.history.positions)
    np.testing.assert_array_equal(a.history.fitness, b.history.fitness)
    assert not np.array_equal(a.history.positions[1:], c.history.positions[1:])


def test_iteration_zero_is_shared_and_then_they_differ():
    runs = {n: run(n, seed=7) for n in ALL}
    first = runs["woa"].history.positions
    for name, r in runs.items():
        np.testing.assert_array_equal(r.history.positions[0], first[0], err_msg=name)
        if name != "woa":
            assert not np.allclose(r.history.positions[1], first[1]), name


def test_woa_adapter_is_optimize():
    opt = optimizers.make_optimizer("woa", n_dims=3, n_whales=N, n_iterations=T, seed=2)
    f = Counting()
    xs = []
    for t in range(T):
        x = opt.ask(t)
        xs.append(x)
        opt.tell(t, x, np.asarray(f(SPACE.decode(x)), np.float32))
    np.testing.assert_array_equal(np.stack(xs), run("woa", seed=2).history.positions)


@pytest.mark.parametrize("name", ["random", "pso", "tpe", "cma_es"])
def test_kill_and_resume_equals_uninterrupted(name, tmp_path):
    full = run(name, seed=5)
    with pytest.raises(KeyboardInterrupt):
        run(name, seed=5, fitness=Counting(fail_at=3), run_dir=tmp_path)
    f = Counting()
    resumed = run(name, seed=5, fitness=f, run_dir=tmp_path)
    assert f.calls == T - 3  # finished iterations are replayed, not evaluated
    np.testing.assert_array_equal(resumed.history.positions, full.history.positions)
    np.testing.assert_array_equal(resumed.history.fitness, full.history.fitness)
    assert resumed.best == full.best


def test_resume_with_another_optimizer_is_refused(tmp_path):
    run("random", run_dir=tmp_path)
    with pytest.raises(ValueError, match="optimizer"):
        run("tpe", run_dir=tmp_path)


@pytest.mark.parametrize("name", ["random", "pso", "tpe", "cma_es"])
def test_nan_is_never_the_leader(name):
    def fitness(values):
        x = np.asarray(values["x"])
        return np.where(x > 0, np.nan, -np.abs(x))

    r = run(name, fitness=fitness)
    assert np.isfinite(r.best_fitness) and r.best["x"] <= 0


def test_minimise():
    r = run("tpe", fitness=lambda v: (np.asarray(v["x"]) - 1.0) ** 2, maximize=False)
    assert r.best_fitness == pytest.approx(float(np.nanmin(r.history.fitness)))


def test_bad_names_are_refused():
    with pytest.raises(ValueError, match=r"optimizer must be one of \['woa', 'random'"):
        run("cmaes")
    with pytest.raises(ValueError, match="runs on the host"):
        optimize(lambda v: v["x"], SPACE, backend="jax", optimizer="pso")


def test_tpe_learns_on_a_smooth_function():
    """TPE beats its own random start (a check that tell reaches the sampler)."""
    r = optimize(Counting(), SPACE, n_whales=8, n_iterations=8, seed=0, backend="host",
                 optimizer="tpe")
    assert r.history.leader_fitness[-1] > r.history.leader_fitness[0]
    assert np.nanmean(r.history.fitness[-2:]) > np.nanmean(r.history.fitness[0])


def test_cma_es_learns_on_a_smooth_function():
    """CMA-ES beats its own random start and moves its mean (tell reaches evosax)."""
    r = optimize(Counting(), SPACE, n_whales=8, n_iterations=12, seed=0, backend="host",
                 optimizer="cma_es")
    assert r.history.leader_fitness[-1] > r.history.leader_fitness[0]
    assert np.nanmean(r.history.fitness[-3:]) > np.nanmean(r.history.fitness[0])
    assert r.best["x"] == pytest.approx(1.0, abs=1.0)


def test_cma_es_settings_and_refusals():
    opt = optimizers.make_optimizer("cma_es", n_dims=3, n_whales=N, n_iterations=T, seed=0,
                                    maximize=False)
    assert float(opt.params.std_init) == optimizers.CMAES.STD_INIT
    x0 = opt.ask(0)
    opt.tell(0, x0, np.arange(N, dtype=np.float32))  # whale i has rank i
    # the mean moves from the centre to the weighted mean of the better half (Hansen Eq. 41-42)
    w = np.asarray(opt.params.weights[: N // 2])
    np.testing.assert_allclose(np.asarray(opt.state.mean),
                               0.5 + w @ (x0[: N // 2] - 0.5), rtol=1e-5)
    with pytest.raises(ValueError, match="cma_es' needs n_whales >= 2"):
        optimizers.make_optimizer("cma_es", n_dims=3, n_whales=1, n_iterations=T, seed=0)


def test_evosax_objects_are_shared_between_runs():
    """One evosax object per (algorithm, N, D): a second run compiles nothing new."""
    a = optimizers.make_optimizer("pso", n_dims=3, n_whales=N, n_iterations=T, seed=0)
    b = optimizers.make_optimizer("pso", n_dims=3, n_whales=N, n_iterations=T, seed=1)
    c = optimizers.make_optimizer("cma_es", n_dims=3, n_whales=N, n_iterations=T, seed=1)
    assert a.es is b.es and c.es is not a.es
