"""optimize(encoding="centred"): WOA in [-1, 1]^D, the same algorithm; "unit" stays the default."""

import json
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from woa_jax import optimize, woa
from woa_jax.checkpoint import SETTINGS_FILE
from woa_jax.search import make_run
from woa_jax.space import SearchSpace, Uniform

pytestmark = pytest.mark.filterwarnings("ignore::woa_jax.BoundWarning")
D = 10
SPACE = SearchSpace({f"x{i}": Uniform(-100.0, 100.0) for i in range(D)})
KW = dict(n_whales=20, n_iterations=50, seed=1, maximize=False)


def sphere(values):
    """The sphere on SPACE: its minimum at the centre of the box."""
    x = jnp.stack([values[f"x{i}"] for i in range(D)], axis=-1)
    return jnp.sum(x * x, axis=-1)


def test_centred_is_woa_on_the_box_minus_one_to_one():
    r = optimize(sphere, SPACE, encoding="centred", **KW)
    params = woa.make_params(-np.ones(D), np.ones(D), n_whales=20, n_iterations=50)
    run = make_run(lambda x: sphere(SPACE.decode((x + 1.0) * 0.5)), params)
    state, trace = jax.jit(run)(jax.random.PRNGKey(1))
    np.testing.assert_array_equal(r.history.positions, (np.asarray(trace.positions) + 1) * 0.5)
    np.testing.assert_array_equal(r.history.fitness, np.asarray(trace.fitness))
    np.testing.assert_array_equal(r.best_position, (np.asarray(state.leader_position) + 1) * 0.5)
    assert r.history.positions.min() >= 0.0 and r.history.positions.max() <= 1.0


def test_centred_removes_the_pull_to_the_lower_corner():
    """Optimum at the box centre: the unit box's origin is a corner, the centred one's is not."""
    unit = optimize(sphere, SPACE, **KW)
    centred = optimize(sphere, SPACE, encoding="centred", **KW)
    assert centred.best_fitness < 0.1 and unit.best_fitness > 100.0  # seed 1: 0.015 vs 690


def test_default_is_unit_and_host_equals_jax_when_centred():
    a = optimize(sphere, SPACE, **KW)
    b = optimize(sphere, SPACE, encoding="unit", **KW)
    np.testing.assert_array_equal(a.history.positions, b.history.positions)
    j = optimize(sphere, SPACE, encoding="centred", backend="jax", **KW)
    h = optimize(lambda v: np.asarray(sphere(v)), SPACE, encoding="centred", backend="host",
                 **KW)
    np.testing.assert_allclose(h.history.positions, j.history.positions, atol=1e-5)


def test_run_dir_records_the_encoding_and_refuses_another(tmp_path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        optimize(sphere, SPACE, run_dir=tmp_path / "u", **KW)
        optimize(sphere, SPACE, run_dir=tmp_path / "c", encoding="centred", **KW)
    assert "encoding" not in json.loads((tmp_path / "u" / SETTINGS_FILE).read_text())
    assert json.loads((tmp_path / "c" / SETTINGS_FILE).read_text())["encoding"] == "centred"
    with pytest.raises(ValueError, match="encoding"):
        optimize(sphere, SPACE, run_dir=tmp_path / "c", **KW)


def test_bad_encodings_are_refused():
    with pytest.raises(ValueError, match=r"encoding must be one of \['unit', 'centred'\]"):
        optimize(sphere, SPACE, encoding="center", **KW)
    with pytest.raises(ValueError, match="encoding 'centred' is a WOA option"):
        optimize(sphere, SPACE, encoding="centred", optimizer="random", **KW)
