"""Per-episode car randomisation (``default_params(car_spread=)``): each reset draws the
episode's factors, the step drives that car, ``reset_at`` and the default are the nominal car."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import car as car_lib
from sim_track.env import SimTrackEnv

ENV = SimTrackEnv()


def _braking_decel(spread: float | dict, n: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """(mu factor, km/h lost in 10 steps of full brake from 100 km/h) over n resets."""
    p = ENV.default_params(max_steps=50, car_spread=spread, random_start=True, n_starts=1,
                           start_speed_kmh=0.0)
    p = p.replace(start_u=jnp.full_like(p.start_u, 100 / 3.6))

    def one(key: jax.Array) -> tuple[jax.Array, jax.Array]:
        _, st = ENV.reset(key, p)
        u0 = st.car.u
        for _ in range(10):
            _, st, *_ = ENV.step(key, st, jnp.array([0.0, 0.0, 1.0]), p)
        return st.car_scale, (u0 - st.car.u) * 3.6

    scale, lost = jax.jit(jax.vmap(one))(jax.random.split(jax.random.key(0), n))
    return np.asarray(scale), np.asarray(lost)


def test_default_has_no_spread_and_reset_at_is_the_nominal_car():
    p = ENV.default_params()
    assert p.car_spread == ()
    _, st = ENV.reset(jax.random.key(1), p)
    assert st.car_scale.shape == (0,)
    ps = ENV.default_params(car_spread=0.3)
    _, st = ENV.reset_at(0, ps)
    np.testing.assert_array_equal(np.asarray(st.car_scale), np.ones(len(car_lib.SPREAD_FIELDS)))


def test_each_reset_draws_factors_within_the_spread():
    scale, _ = _braking_decel(0.25)
    assert scale.shape == (64, len(car_lib.SPREAD_FIELDS))
    assert scale.min() >= 0.75 and scale.max() <= 1.25
    assert scale.std(axis=0).min() > 0.1  # spread out, not one draw for all episodes
    assert len(np.unique(scale[:, 0])) == 64


def test_the_step_drives_the_episodes_car():
    # locked-wheel braking is grip-bound: the speed lost follows the drawn grip factor
    scale, lost = _braking_decel({"mu": 0.3})
    _, nominal = _braking_decel({})
    assert np.ptp(nominal) == 0.0
    ratio = lost / nominal[0]
    np.testing.assert_allclose(ratio, scale[:, 0], rtol=0.08)
    assert ratio.min() < 0.85 and ratio.max() > 1.15


def test_an_episode_keeps_its_car_and_the_next_one_draws_anew():
    p = ENV.default_params(max_steps=5, car_spread=0.2)
    _, st = ENV.reset(jax.random.key(2), p)
    first = np.asarray(st.car_scale)
    step = jax.jit(ENV.step)
    for t in range(5):
        _, st, _, term, trunc, _ = step(jax.random.key(10 + t), st, jnp.array([0.0, 0.5, 0.0]), p)
        if t < 4:
            np.testing.assert_array_equal(np.asarray(st.car_scale), first)
    assert bool(trunc) and not np.array_equal(np.asarray(st.car_scale), first)


@pytest.mark.parametrize("bad, says", [
    (1.5, "from 0 to 0.9"), ({"grip": 0.1}, "not a scalar car constant; allowed"),
    ({"gear_ratios": 0.1}, "not a scalar car constant"), ({"mu": -0.1}, "car_spread['mu']"),
    ({"dynamic": 0.1}, "not a scalar car constant"), ({"tyre_slip": 0.1}, "not a scalar"),
    ("0.2", "a relative spread (float) or a {car constant: spread} mapping"),
    (True, "a relative spread"),
])
def test_bad_spreads_name_the_field_and_the_allowed_values(bad, says):
    with pytest.raises(ValueError) as e:
        ENV.default_params(car_spread=bad)
    assert says in str(e.value)


def test_the_dynamic_car_spreads_its_own_constants():
    p = ENV.default_params(dynamic=True, car_spread=0.2)
    assert tuple(n for n, _ in p.car_spread) == tuple(sorted(car_lib.DYNAMIC_SPREAD_FIELDS))
    _, st = ENV.reset(jax.random.key(3), p)
    car = car_lib.scale_car(p.car, tuple(n for n, _ in p.car_spread), st.car_scale)
    assert car.dynamic and float(car.yaw_inertia) != float(p.car.yaw_inertia)
