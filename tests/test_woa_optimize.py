"""optimize(): jax path == host path, keys, history, bound warnings, checkpoints, resume."""

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from woa_jax import BoundWarning, optimize
from woa_jax.checkpoint import CHECKPOINT_FILE, SETTINGS_FILE
from woa_jax.experiment.hparams import search_space
from woa_jax.space import Integer, SearchSpace, Uniform

SPACE = search_space("wide")
pytestmark = pytest.mark.filterwarnings("ignore::woa_jax.BoundWarning")


def _fitness(xp, values):
    """A smooth fitness, written once for NumPy and for JAX."""
    f32 = xp.float32
    g = xp.abs(values["gamma"].astype(f32) - f32(0.95))
    b = xp.abs(values["batch_size"].astype(f32) - f32(50.0)) * f32(1e-3)
    a = xp.abs(xp.log(values["actor_lr"].astype(f32)) - f32(np.log(7e-4)))
    return -(g + b + a)


def jax_fitness(values):
    return _fitness(jnp, values)


def host_fitness(values):
    assert isinstance(values["gamma"], np.ndarray)
    return _fitness(np, values)


def exact_fitness(values):
    """Integer arithmetic only: bit-identical in NumPy and XLA whatever XLA fuses."""
    xp = np if isinstance(values["batch_size"], np.ndarray) else jnp
    return -xp.abs(values["batch_size"] - 50) - (values["gamma"] > 0.95).astype(xp.int32)


def _same(r1, r2):
    np.testing.assert_array_equal(r1.history.positions, r2.history.positions)
    np.testing.assert_array_equal(r1.history.fitness, r2.history.fitness)
    np.testing.assert_array_equal(r1.history.leader_position, r2.history.leader_position)
    np.testing.assert_array_equal(r1.history.leader_fitness, r2.history.leader_fitness)
    for n in SPACE.names:
        np.testing.assert_array_equal(r1.history.values[n], r2.history.values[n])
    assert r1.best == r2.best and r1.best_fitness == r2.best_fitness
    assert r1.n_evaluations == r2.n_evaluations


KW = dict(n_whales=6, n_iterations=12, seed=3)


@pytest.fixture(scope="module")
def jax_result():
    return optimize(jax_fitness, SPACE, backend="jax", **KW)


def test_auto_picks_backends(jax_result):
    assert jax_result.backend == "jax"
    r = optimize(host_fitness, SPACE, n_whales=2, n_iterations=1)
    assert r.backend == "host"


def test_jax_path_equals_host_path_on_same_fitness_values(jax_result):
    # XLA may fuse and re-associate float ops of a fitness differently from NumPy, so feed
    # the host path the jax path's fitness values, checking it asks for the same points
    seen = []

    def replay(values):
        t = len(seen)
        for n in SPACE.names:
            np.testing.assert_array_equal(values[n], jax_result.history.values[n][t])
        seen.append(t)
        return jax_result.history.fitness[t]

    host = optimize(replay, SPACE, backend="host", **KW)
    assert host.backend == "host" and seen == list(range(12))
    _same(jax_result, host)


def test_jax_path_equals_host_path_exact_fitness():
    rj = optimize(exact_fitness, SPACE, backend="jax", **KW)
    rh = optimize(exact_fitness, SPACE, backend="host", **KW)
    assert rj.backend == "jax" and rh.backend == "host"
    _same(rj, rh)
    assert len(np.unique(rj.history.fitness)) > 5


def test_jax_stepwise_path_equals_scan_and_calls_back(jax_result):
    seen = []

    def cb(t, values, fitness, state):
        seen.append((t, values["batch_size"].copy(), fitness.copy(), int(state.iteration)))

    r = optimize(jax_fitness, SPACE, backend="jax", on_iteration=cb, **KW)
    _same(jax_result, r)
    assert [s[0] for s in seen] == list(range(12))
    assert [s[3] for s in seen] == list(range(1, 13))
    np.testing.assert_array_equal(np.stack([s[2] for s in seen]), r.history.fitness)
    np.testing.assert_array_equal(np.stack([s[1] for s in seen]),
                                  r.history.values["batch_size"])


def test_result_contents(jax_result):
    r = jax_result
    assert r.n_evaluations == 6 * 12 and r.n_iterations == 12
    assert r.history.positions.shape == (12, 6, 5)
    assert list(r.best) == list(SPACE.names)
    assert isinstance(r.best["batch_size"], int)
    assert r.best_fitness == r.history.fitness.max()
    assert r.best_fitness == r.history.leader_fitness[-1]
    assert (np.diff(r.history.leader_fitness) >= 0).all()
    SPACE.bounds_check(r.best)
    assert "best" in r.summary() and "72 evaluations" in r.summary()


def test_host_values_are_decoded_numpy():
    seen = {}

    def fit(values):
        seen.update(values)
        return np.zeros(4)

    optimize(fit, SPACE, n_whales=4, n_iterations=1, backend="host")
    assert list(seen) == list(SPACE.names)
    assert all(isinstance(v, np.ndarray) and v.shape == (4,) for v in seen.values())
    assert seen["batch_size"].dtype == np.int32
    SPACE.bounds_check({k: v for k, v in seen.items()})


@pytest.fixture(scope="module")
def host_result():
    return optimize(host_fitness, SPACE, backend="host", **KW)


def test_same_seed_same_run_other_seed_other_run(jax_result, host_result):
    again = optimize(jax_fitness, SPACE, backend="jax", **KW)
    _same(jax_result, again)
    again = optimize(host_fitness, SPACE, backend="host", **KW)
    _same(host_result, again)
    other = optimize(host_fitness, SPACE, backend="host", **{**KW, "seed": 4})
    assert not np.array_equal(other.history.positions, host_result.history.positions)


def test_keys_fresh_per_iteration_and_equal_on_both_paths():
    keys = []

    def host(key, values):
        keys.append(np.asarray(key))
        return np.asarray(jax.random.uniform(key, (3,)))

    def pure(key, values):
        return jax.random.uniform(key, (3,))

    rh = optimize(host, SPACE, n_whales=3, n_iterations=5, fitness_with_key=True,
                  backend="host")
    rj = optimize(pure, SPACE, n_whales=3, n_iterations=5, fitness_with_key=True)
    assert rj.backend == "jax"
    assert len({k.tobytes() for k in keys}) == 5
    np.testing.assert_array_equal(rh.history.fitness, rj.history.fitness)
    np.testing.assert_array_equal(rh.history.positions, rj.history.positions)


def test_minimize_and_nan_never_leader():
    def fit(values):
        f = np.abs(values["x"] - 0.25)
        f[0] = np.nan
        f[1] = -np.inf
        return f

    space = SearchSpace({"x": Uniform(0.0, 1.0)})
    r = optimize(fit, space, n_whales=5, n_iterations=15, maximize=False, backend="host")
    assert np.isfinite(r.best_fitness) and r.best_fitness >= 0
    valid = r.history.fitness[:, 2:]
    assert r.best_fitness == valid.min()
    assert abs(r.best["x"] - 0.25) < 0.05


def test_bound_warning_names_dimension():
    space = SearchSpace({"lr": Uniform(0.0, 1.0), "n": Integer(1, 100)})
    with pytest.warns(BoundWarning, match=r"lr=.*upper bound") as rec:
        r = optimize(lambda v: v["lr"] - 1e-4 * (v["n"] - 50.0) ** 2, space, n_whales=8,
                     n_iterations=20, backend="jax")
    assert r.at_bound == {"lr": True, "n": False}
    assert "lr" in r.warning and "n=" not in r.warning
    assert "n=" not in str(rec[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        ok = optimize(lambda v: -((v["lr"] - 0.5) ** 2) - 1e-4 * (v["n"] - 50.0) ** 2, space,
                      n_whales=8, n_iterations=10)
    assert not any(ok.at_bound.values()) and ok.warning is None


def test_bad_arguments():
    with pytest.raises(ValueError, match="backend"):
        optimize(host_fitness, SPACE, backend="gpu")
    with pytest.raises(ValueError, match="variant"):
        optimize(host_fitness, SPACE, variant="vector")
    with pytest.raises(ValueError, match="one fitness per whale"):
        optimize(lambda v: np.zeros(3), SPACE, n_whales=4, backend="host")
    with pytest.raises(ValueError, match="one fitness per whale"):
        optimize(lambda v: jnp.zeros(3), SPACE, n_whales=4)
    with pytest.raises(ValueError, match="SearchSpace"):
        optimize(host_fitness, {"a": Uniform(0, 1)})


def test_checkpoint_resume_and_refusal(tmp_path, host_result):
    calls = []

    def fit(values):
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt  # simulated crash in iteration 4
        return host_fitness(values)

    with pytest.raises(KeyboardInterrupt):
        optimize(fit, SPACE, backend="host", run_dir=tmp_path, **KW)
    assert (tmp_path / CHECKPOINT_FILE).exists()
    settings = json.loads((tmp_path / SETTINGS_FILE).read_text())
    assert settings["n_whales"] == 6 and settings["space"][0]["name"] == "actor_lr"
    resumed = optimize(fit, SPACE, backend="host", run_dir=tmp_path, **KW)
    assert len(calls) == 5 + 8  # iterations 4 .. 11 only
    _same(host_result, resumed)
    # a finished run returns without evaluating, also on the other backend
    done = optimize(jax_fitness, SPACE, backend="jax", run_dir=tmp_path, **KW)
    _same(host_result, done)
    with pytest.raises(ValueError, match="n_iterations"):
        optimize(fit, SPACE, backend="host", run_dir=tmp_path, **{**KW, "n_iterations": 13})
    with pytest.raises(ValueError, match="space"):
        optimize(fit, search_space("paper"), backend="host", run_dir=tmp_path, **KW)
    with pytest.raises(ValueError, match="seed"):
        optimize(fit, SPACE, backend="host", run_dir=tmp_path, **{**KW, "seed": 9})
