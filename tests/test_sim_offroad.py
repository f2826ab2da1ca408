"""The JAX car off the road: under "reference" rules it drives on, on the off-road surface
(rays -1, lower grip, more rolling resistance) and can come back; under "paper" the same
drive ends where it leaves the road; the barrier stand-in ends it; rules are vmappable data."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import obs as obs_lib
from sim_track import rules as rules_lib
from sim_track.car import (
    MU,
    MU_OFFROAD,
    ROLLING,
    ROLLING_OFFROAD,
    car_at_rest,
    car_step,
    default_car,
)
from sim_track.env import SimTrackEnv

ENV = SimTrackEnv()
TP = obs_lib.TRACK_POS.start
# on the road, then aim 1.3 half-widths left of the centre (off the road), then back to it
TARGETS = np.array([0.0] * 100 + [1.3] * 300 + [0.0] * 300, np.float32)
TURN_BACK = 400


def _policy(obs, target, speed_kmh=40.0):
    """Steer to a lateral target (in half-widths), hold about speed_kmh."""
    angle, pos, vx = obs[0] * jnp.pi, obs[TP], obs[obs_lib.SPEED.start] * 300.0
    steer = angle * 10.0 / jnp.pi - (pos - target)
    return jnp.stack([steer, jnp.where(vx < speed_kmh, 0.6, 0.0), 0.0])


@functools.partial(jax.jit, static_argnums=2)
def _drive(params, targets, vmapped=False):
    def run(params):
        obs, st = ENV.reset(jax.random.key(0), params)

        def body(c, tg):
            obs, st = c
            o, s2, r, te, tr, info = ENV.step(jax.random.key(1), st, _policy(obs, tg), params)
            return (o, s2), (info["terminal_obs"], te, info["off_track"], info["barrier"],
                             s2.car.u, s2.car.x, s2.off_road)

        return jax.lax.scan(body, (obs, st), targets)[1]

    return jax.vmap(run)(params) if vmapped else run(params)


def _np(out):
    return jax.tree.map(np.asarray, out)


@functools.cache
def _reference():
    return _np(_drive(ENV.default_params("aalborg", rules="reference"), jnp.asarray(TARGETS)))


def test_reference_rules_drive_on_off_the_road_with_rays_at_minus_one_and_come_back():
    tobs, term, off, barrier, u, x, off_road = _reference()
    tp = tobs[:, TP]
    assert not term.any()  # the whole drive is one episode
    first = int(np.argmax(off))
    assert 150 < first < TURN_BACK and off[first:TURN_BACK].all()  # off the road for long
    assert 1.2 < tp.max() < rules_lib.BARRIER_TRACK_POS
    np.testing.assert_array_equal(off, np.abs(tp) > 1.0)
    np.testing.assert_array_equal(off_road, off)  # the state carries the surface
    rays = tobs[:, obs_lib.TRACK]
    minus_one = np.float32(-1.0) / np.float32(obs_lib.RANGEFINDER_RANGE_M)  # scaled -1
    np.testing.assert_array_equal(rays[off], minus_one)
    assert (rays[~off] >= 0.0).all()
    # steered back: on the road again, near the centre, for the last 200 steps
    back = np.flatnonzero(off)[-1] + 1
    assert back < len(TARGETS) - 200 and not off[back:].any()
    assert abs(tp[-1]) < 0.2 and u[-1] * 3.6 > 35.0


def test_paper_rules_end_the_same_drive_where_it_leaves_the_road():
    tobs, term, off, barrier, u, x, off_road = _np(
        _drive(ENV.default_params("aalborg", rules="paper"), jnp.asarray(TARGETS)))
    ref = _reference()
    first = int(np.argmax(ref[2]))
    assert int(np.argmax(term)) == first and not term[:first].any()
    assert off[first] and abs(tobs[first, TP]) > 1.0
    # identical up to that step (same car, same surface while on the road)
    np.testing.assert_array_equal(tobs[:first + 1], ref[0][:first + 1])


def test_the_env_uses_the_off_road_surface():
    # the same drive with off-road constants equal to the road's differs only once off
    car = default_car()
    same = car.replace(mu_offroad=car.mu, rolling_offroad=car.rolling)
    p = ENV.default_params("aalborg", rules="reference")
    tobs2, _, off2, _, u2, x2, _ = _np(_drive(p.replace(car=same), jnp.asarray(TARGETS)))
    tobs, _, off, _, u, x, _ = _reference()
    first = int(np.argmax(off))
    np.testing.assert_array_equal(x[:first + 1], x2[:first + 1])
    assert not np.array_equal(x[first + 1:first + 20], x2[first + 1:first + 20])


def _coast(off_road, u0=20.0, steps=100, action=(0.0, 0.0, 0.0)):
    # no engine braking: off the road the tyres would limit it too, hiding the rolling term
    car = default_car(engine_brake=0.0)
    st = car_at_rest(0.0, 0.0, 0.0, car)
    st = st.replace(u=jnp.float32(u0), gear=jnp.int32(2 if u0 * 3.6 > 50 else 1),
                    shift=jnp.float32(0.0))
    a = jnp.asarray(action, jnp.float32)

    def body(s, _):
        return car_step(s, a, car, jnp.float32(0.02), off_road), s.u

    st, us = jax.lax.scan(body, st, None, length=steps)
    return float(st.u), np.asarray(us)


def test_off_road_slows_the_car_faster_and_grips_less_at_the_same_inputs():
    assert MU_OFFROAD == pytest.approx(MU * 0.4 / 1.2) and ROLLING_OFFROAD == \
        pytest.approx(ROLLING + 0.009)
    # coasting from 72 km/h for 2 s: rolling resistance 0.009 g more off the road
    on, _ = _coast(False)
    off, _ = _coast(True)
    assert 20.0 - off > 20.0 - on + 0.15  # 0.009 * 9.81 m/s^2 * 2 s = 0.18 m/s more
    # full throttle from walking pace: the rear tyres' grip limits the drive off the road
    on_acc, _ = _coast(False, u0=2.0, steps=50, action=(0.0, 1.0, 0.0))
    off_acc, _ = _coast(True, u0=2.0, steps=50, action=(0.0, 1.0, 0.0))
    # (on the road car1-trb1 is torque-limited at walking pace, 154 N m at tickover, so the
    # gap is less than the grip ratio 1/3: 3.3 against 6.1 m/s gained in 1 s)
    assert off_acc - 2.0 < 0.6 * (on_acc - 2.0)
    # full lock at 50 km/h: the yaw rate is grip-limited, lower off the road
    car = default_car()
    st = car_at_rest(0.0, 0.0, 0.0, car).replace(u=jnp.float32(14.0),
                                                 wheel_angle=car.steer_lock)  # held at lock
    a = jnp.asarray([1.0, 0.3, 0.0], jnp.float32)
    r_on = float(car_step(st, a, car, jnp.float32(0.02), False).yaw_rate)
    r_off = float(car_step(st, a, car, jnp.float32(0.02), True).yaw_rate)
    assert 0.0 < r_off < 0.5 * r_on


def test_barrier_stand_in_ends_the_episode():
    # aim past the barrier: the episode ends (terminated, barrier) once |trackPos| > 1.6
    far = np.array([0.0] * 100 + [2.5] * 400, np.float32)
    tobs, term, off, barrier, *_ = _np(
        _drive(ENV.default_params("aalborg", rules="reference"), jnp.asarray(far)))
    end = int(np.argmax(term))
    assert term.any() and barrier[end] and not barrier[:end].any()
    assert abs(tobs[end, TP]) > rules_lib.BARRIER_TRACK_POS
    assert (np.abs(tobs[:end, TP]) <= rules_lib.BARRIER_TRACK_POS).all() and off[:end].any()
    # a nearer barrier ends the 1.3-target drive
    tobs, term, off, barrier, *_ = _np(_drive(
        ENV.default_params("aalborg", rules="reference", barrier_track_pos=1.2),
        jnp.asarray(TARGETS)))
    end = int(np.argmax(term))
    assert barrier[end] and 1.2 < abs(tobs[end, TP]) < 1.3


def test_rules_are_data_vmapped_over_envs():
    ps = [ENV.default_params("aalborg", rules=r) for r in ("paper", "reference")]
    stacked = jax.tree.map(lambda *xs: jnp.stack(xs), *ps)
    tobs, term, *_ = _np(_drive(stacked, jnp.asarray(TARGETS), True))
    ref = _reference()
    np.testing.assert_array_equal(term[1], ref[1])
    assert term[0].any() and not term[1].any()
    assert ps[1].offroad_ends.dtype == jnp.bool_ and not bool(ps[1].offroad_ends)
    assert int(ps[1].no_progress_steps) == 0
    assert int(ENV.default_params("aalborg", rules="reference",
                                  no_progress_steps=50).no_progress_steps) == 50
    with pytest.raises(ValueError, match="unknown rule set"):
        ENV.default_params("aalborg", rules="gym")


def test_gym_env_takes_rules():
    import gymnasium

    import sim_track.gym  # noqa: F401  (registers the ids)

    steps = {}
    for rules in ("paper", "reference"):
        env = gymnasium.make("SimTrack-Aalborg-v0", rules=rules)
        obs, _ = env.reset(seed=0)
        for k, tg in enumerate(TARGETS[:TURN_BACK]):
            obs, r, term, trunc, info = env.step(np.asarray(_policy(jnp.asarray(obs), tg)))
            steps[rules] = (k, term, obs[TP])
            if term or trunc:
                break
        env.close()
    first = int(np.argmax(_reference()[2]))
    assert steps["paper"][:2] == (first, True) and steps["paper"][2] > 1.0
    assert steps["reference"][:2] == (TURN_BACK - 1, False) and steps["reference"][2] > 1.0
