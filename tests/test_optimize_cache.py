"""optimize()'s compiled-run cache (a trace counter proves what re-traces) and NumPy decode."""

import gc
import weakref

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from woa_jax import optimize
from woa_jax.search import _decode_numpy, cache_info, clear_cache
from woa_jax.space import Integer, LogUniform, SearchSpace, Uniform

pytestmark = pytest.mark.filterwarnings("ignore::woa_jax.BoundWarning")


def _space(hi: float = 1.0) -> SearchSpace:
    return SearchSpace({"x": Uniform(0.0, hi), "lr": LogUniform(1e-4, 1e-1), "n": Integer(1, 9)})


KW = dict(n_whales=4, n_iterations=5, seed=1, backend="jax")


def counted():
    """A JAX fitness and the list of its Python calls (each one is a trace on the jax path)."""
    calls = []

    def fit(values):
        calls.append(1)
        return -(values["x"] - 0.3) ** 2 - jnp.abs(jnp.log10(values["lr"]) + 2.0) - 0.01 * (
            values["n"] - 4.0) ** 2

    return fit, calls


def _same(r1, r2):
    np.testing.assert_array_equal(r1.history.positions, r2.history.positions)
    np.testing.assert_array_equal(r1.history.fitness, r2.history.fitness)
    np.testing.assert_array_equal(r1.history.leader_fitness, r2.history.leader_fitness)
    for n in r1.history.values:
        np.testing.assert_array_equal(r1.history.values[n], r2.history.values[n])
    assert r1.best == r2.best and r1.best_fitness == r2.best_fitness


@pytest.fixture(autouse=True)
def _fresh_cache():
    clear_cache()
    yield
    clear_cache()


def test_same_function_does_not_retrace_and_gives_the_same_bits():
    fit, calls = counted()
    first = optimize(fit, _space(), **KW)
    traced = len(calls)
    assert traced >= 1 and cache_info()["misses"] == 1
    second = optimize(fit, _space(), **KW)  # an equal space, another object
    assert len(calls) == traced and cache_info()["hits"] == 1
    _same(first, second)
    other_seed = optimize(fit, _space(), **{**KW, "seed": 2})  # the seed is data
    assert len(calls) == traced
    assert not np.array_equal(other_seed.history.positions, first.history.positions)
    clear_cache()
    uncached = optimize(fit, _space(), **KW)
    assert len(calls) == 2 * traced  # traced and compiled anew, and the same bits
    _same(first, uncached)


def test_auto_backend_traces_once():
    fit, calls = counted()
    r = optimize(fit, _space(), n_whales=4, n_iterations=5)
    assert r.backend == "jax"
    n = len(calls)  # eval_shape's probe and the trace of the run
    r2 = optimize(fit, _space(), n_whales=4, n_iterations=5)
    assert r2.backend == "jax" and len(calls) == n
    _same(r, r2)


def test_another_function_retraces():
    f, f_calls = counted()
    g, g_calls = counted()  # the same code, another function object
    rf = optimize(f, _space(), **KW)
    n = len(f_calls)
    rg = optimize(g, _space(), **KW)
    assert len(g_calls) == n and len(f_calls) == n
    _same(rf, rg)
    # a lambda written at the call is a new function at every call: it recompiles
    for i in range(2):
        optimize(lambda v: f(v), _space(), **KW)
        assert len(f_calls) == n * (i + 2)
    optimize(f, _space(), **KW)
    assert len(f_calls) == 3 * n


@pytest.mark.parametrize("change", [
    {"n_whales": 5}, {"n_iterations": 6}, {"variant": "per_dimension"}, {"maximize": False},
    {"space": "wider"},
])
def test_other_static_settings_retrace(change):
    fit, calls = counted()
    optimize(fit, _space(), **KW)
    n = len(calls)
    space = _space(2.0) if change.pop("space", None) else _space()  # bounds are traced in
    r = optimize(fit, space, **{**KW, **change})
    assert len(calls) == 2 * n and cache_info()["entries"] == 2
    optimize(fit, space, **{**KW, **change})
    assert len(calls) == 2 * n
    if "n_whales" in change:
        assert r.history.positions.shape == (5, 5, 3)


def test_stepwise_path_is_cached_too():
    fit, calls = counted()
    scan = optimize(fit, _space(), **KW)
    n = len(calls)
    seen = []
    r1 = optimize(fit, _space(), on_iteration=lambda t, *a: seen.append(t), **KW)
    n_step = len(calls) - n
    assert n_step >= 1  # the step is its own program, traced once for every t
    r2 = optimize(fit, _space(), on_iteration=lambda t, *a: seen.append(t), **KW)
    assert len(calls) == n + n_step and seen == 2 * list(range(5))
    _same(scan, r1)
    _same(scan, r2)


def test_cache_holds_the_fitness_weakly_and_bound_methods_hit():
    fit, _ = counted()
    optimize(fit, _space(), **KW)
    ref = weakref.ref(fit)
    del fit
    gc.collect()
    assert ref() is None  # the cache did not keep it alive
    other, _ = counted()
    optimize(other, _space(), **KW)
    assert cache_info()["entries"] == 1  # the dead entry was dropped

    class Model:
        def __init__(self):
            self.fit, self.calls = counted()

        def fitness(self, values):
            return self.fit(values)

    m = Model()
    optimize(m.fitness, _space(), **KW)  # `m.fitness` is a new object at every access
    n = len(m.calls)
    optimize(m.fitness, _space(), **KW)
    assert len(m.calls) == n


def test_bad_settings_still_raise_after_a_cached_run():
    fit, _ = counted()
    optimize(fit, _space(), **KW)
    with pytest.raises(ValueError, match="n_whales"):
        optimize(fit, _space(), **{**KW, "n_whales": [4]})  # unhashable: not cached
    with pytest.raises(ValueError, match="n_whales"):
        optimize(fit, _space(), **{**KW, "n_whales": 4.0})  # == 4, but not an int
    with pytest.raises(ValueError, match="variant"):
        optimize(fit, _space(), **{**KW, "variant": "vector"})


def test_numpy_decode_equals_jax_decode():
    space = SearchSpace({"u": Uniform(-2.0, 3.0), "g": Uniform(0.9, 0.999),
                         "lr": LogUniform(1e-5, 1e-2), "tau": LogUniform(1e-4, 5e-2),
                         "b": Integer(16, 512), "k": Integer(-3, 3)})
    rng = np.random.default_rng(0)
    unit = rng.random((4000, space.n_dims), dtype=np.float32)
    edges = np.array([0.0, 1.0, 0.5, 1e-7, 1.0 - 1e-7, -0.25, 1.5], np.float32)
    unit[: edges.size] = edges[:, None]  # the bounds, cell edges and points to clip
    cells = np.arange(space.dims["b"].n_cells + 1, dtype=np.float32) / space.dims["b"].n_cells
    unit[edges.size : edges.size + cells.size, 4] = cells
    ref = jax.jit(space.decode)(jnp.asarray(unit))
    got = _decode_numpy(space, unit)
    assert list(got) == list(space.names)
    for n, d in space.dims.items():
        want = np.asarray(ref[n])
        assert isinstance(got[n], np.ndarray) and got[n].dtype == want.dtype, n
        if isinstance(d, Integer):
            np.testing.assert_array_equal(got[n], want, err_msg=n)
        elif isinstance(d, Uniform):  # float32 rounding of lo + u (hi - lo): eps * |bound|
            atol = np.finfo(np.float32).eps * max(abs(d.lo), abs(d.hi))
            np.testing.assert_allclose(got[n], want, rtol=0, atol=atol, err_msg=n)
        else:  # the rounding of the exponent (|arg| < 16: 1 ulp ~ 1e-6) carried by exp
            np.testing.assert_allclose(got[n], want, rtol=2e-6, atol=0, err_msg=n)
    assert got["b"][0] == 16 and got["b"][1] == 512 and got["k"][5] == -3 and got["k"][6] == 3
    # Python-float results of one point, as Result.best gets them
    one = _decode_numpy(space, unit[10])
    assert all(v.shape == () for v in one.values())
