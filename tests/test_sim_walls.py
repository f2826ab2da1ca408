"""TORCS's walls on the JAX car: where they stand (track XML), and a car held by them."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import walls as walls_lib
from sim_track.car import (
    BODY_LENGTH_M,
    BODY_WIDTH_M,
    car_at_speed,
    default_car,
    magic_formula,
    with_dynamics,
)
from sim_track.env import SimTrackEnv
from sim_track.tracks import load_subsegments, track_subsegments
from tests.test_sim_tracks import DATA

ENV = SimTrackEnv()


def _segment_walls(sub, name):
    """(left, right) wall distances at the start and end of XML segment ``name``."""
    i = np.flatnonzero(sub.segment_id == sub.segment_names.index(name))
    return sub.wall_left[i[0], 0], sub.wall_left[i[-1], 1], sub.wall_right[i[0], 0], \
        sub.wall_right[i[-1], 1]


def test_aalborgs_walls_follow_torcs_side_rules():
    sub = load_subsegments(DATA / "aalborg.npz")
    # segment 10: its left side "width" 2 m starts from the main track's 3 m (track4.cpp:
    # start width defaults to the previous end width); its right side starts at 10 m (pits)
    l0, l1, r0, r1 = _segment_walls(sub, "10")
    assert (l0, l1, r0, r1) == pytest.approx((5.0 + 3.0, 5.0 + 2.0, 5.0 + 10.0, 5.0 + 10.0))
    # segment 11 narrows the right side to its "end width" 2 m
    assert _segment_walls(sub, "11")[2:] == pytest.approx((15.0, 7.0))
    # segment 20: a 2 m curb (border) on the right, a side from 0 m; the left side opens to 15
    l0, l1, r0, r1 = _segment_walls(sub, "20")
    assert (l0, l1, r0, r1) == pytest.approx((7.0, 20.0, 5.0 + 2.0 + 0.0, 7.0))
    # linear within a segment, sub-segment by sub-segment, and continuous from one to the next
    np.testing.assert_allclose(sub.wall_left[1:, 0], sub.wall_left[:-1, 1], atol=1e-9)
    assert (sub.wall_left > 5.0).all() and (sub.wall_right >= 5.0).all()


def test_alpine_walls_are_at_or_beyond_the_road():
    sub = track_subsegments("alpine-1")
    assert (sub.wall_left >= sub.width / 2).all() and (sub.wall_right >= sub.width / 2).all()


def _drive_to_wall(walls, dynamic=False, steer=0.3, then=0.02, steps=400):
    """The car at 72 km/h on Aalborg's first straight, steered left for 60 steps, then
    ``then``, its speed held at 72 km/h."""
    p = ENV.default_params("aalborg", rules="reference", walls=walls, dynamic=dynamic,
                           max_steps=100_000)
    obs, st = ENV.reset_at(0, p)
    st = st.replace(car=car_at_speed(st.car.x, st.car.y, st.car.yaw, jnp.float32(20.0), p.car))

    def body(c, k):
        obs, st = c
        a = jnp.stack([jnp.where(k < 60, steer, then), jnp.where(obs[21] * 300 < 72, 1.0, 0.0),
                       0.0])
        obs2, st2, r, term, trunc, info = ENV.step(jax.random.key(0), st, a, p)
        return (obs2, st2), (info["terminal_obs"][20], st2.car.u, term, info["barrier"],
                             st2.s, obs2[0])

    out = jax.lax.scan(body, (obs, st), jnp.arange(steps))[1]
    return p, [np.asarray(v) for v in out]


def _reach(angle_obs):
    a = np.abs(angle_obs * np.pi)
    return 0.5 * BODY_WIDTH_M * np.cos(a) + 0.5 * BODY_LENGTH_M * np.sin(a)


def test_a_car_pressed_gently_to_the_wall_slides_along_it_at_speed():
    p, (tp, u, term, barrier, s, angle) = _drive_to_wall(True, steer=0.05, then=0.01)
    assert not term.any() and not barrier.any()
    assert float(walls_lib.walls_at(p.track, jnp.zeros((), jnp.int32),
                                    jnp.zeros(())).left) == pytest.approx(8.0)
    reach = _reach(angle)
    held = np.flatnonzero(tp > 1.0)
    assert held.size > 200  # at the wall for most of the drive
    # never past the wall (segment 10's left wall: 8 m to 7 m over 120 m): the corner that
    # reaches farthest stays inside it, and touches it while held
    wl = np.interp(s, [0.0, 120.0], [8.0, 7.0])
    assert (tp * 5.0 + reach <= wl + 1e-3).all()
    assert np.abs(tp[held[-50:]] * 5.0 + reach[held[-50:]] - wl[held[-50:]]).max() < 0.05
    assert u[held].min() * 3.6 > 60.0  # the wall takes little speed at a small angle


def test_a_car_driven_hard_into_the_wall_stops_there():
    _, (tp, u, term, barrier, s, angle) = _drive_to_wall(True, steer=0.3, then=0.3)
    assert not term.any() and not barrier.any()
    wl = np.interp(s, [0.0, 120.0], [8.0, 7.0])
    assert (tp * 5.0 + _reach(angle) <= wl + 1e-3).all()
    assert u[-100:].max() * 3.6 < 5.0 and tp[-1] > 1.0  # stuck against it, as TORCS's car


def test_without_walls_the_same_drive_ends_at_the_barrier_stand_in():
    _, (tp, u, term, barrier, s, angle) = _drive_to_wall(False)
    first = int(np.argmax(term))
    assert term.any() and barrier[first] and tp[first] > 1.6


def test_the_dynamic_car_loses_half_its_speed_into_the_wall():
    car = with_dynamics(default_car(), True)
    st = car_at_speed(jnp.float32(0.0), jnp.float32(4.0), jnp.float32(0.2), jnp.float32(20.0),
                      car)
    st = st.replace(v=jnp.float32(1.0))
    d = jnp.float32(4.0)
    here = walls_lib.Walls(jnp.float32(4.5), jnp.float32(5.0), jnp.float32(0.0),
                           jnp.float32(0.0))
    dt = jnp.float32(0.02)
    moved, d_new = walls_lib.hold(st, d, jnp.float32(0.0), here, car, dt)
    reach = 0.5 * BODY_WIDTH_M * np.cos(0.2) + 0.5 * BODY_LENGTH_M * np.sin(0.2)
    assert float(d_new) == pytest.approx(4.5 - reach, abs=1e-5)
    assert float(moved.y) == pytest.approx(4.5 - reach, abs=1e-5)
    across = lambda c: float(c.u * np.sin(0.2) + c.v * np.cos(0.2))  # noqa: E731
    along = lambda c: float(c.u * np.cos(0.2) - c.v * np.sin(0.2))  # noqa: E731
    assert across(moved) == pytest.approx((1 - walls_lib.WALL_REBOUND) * across(st), rel=1e-5)
    assert along(moved) == pytest.approx(along(st), rel=1e-5)
    # a car clear of both walls is left alone
    free, d_free = walls_lib.hold(st, jnp.float32(0.0), jnp.float32(0.0), here, car, dt)
    assert float(d_free) == 0.0 and float(free.u) == float(st.u)


def test_the_kinematic_car_scrubs_speed_by_its_angle_into_the_wall():
    car = default_car()
    st = car_at_speed(jnp.float32(0.0), jnp.float32(4.0), jnp.float32(0.0), jnp.float32(20.0),
                      car)
    dt = jnp.float32(0.02)

    def decel(yaw, left_dir=0.0):
        here = walls_lib.Walls(jnp.float32(4.5), jnp.float32(5.0), jnp.float32(left_dir),
                               jnp.float32(0.0))
        moved, d_new = walls_lib.hold(st.replace(yaw=jnp.float32(yaw)), jnp.float32(4.0),
                                      jnp.float32(0.0), here, car, dt)
        assert float(d_new) < 4.5 - 0.5 * BODY_WIDTH_M + 1e-6  # moved back inside
        return (20.0 - float(moved.u)) / 0.02

    # parallel to the wall: no drag; along the wall's direction where it closes in: the same
    assert decel(0.0) == 0.0 and decel(-0.3, left_dir=-0.3) == pytest.approx(0.0, abs=1e-4)
    # pointing away from it: none; into it: mu g MF(sin a) sin a, growing with the angle
    assert decel(-0.2) == 0.0
    small, large = decel(0.05), decel(0.4)
    assert 0.0 < small < 1.0 < 3.0 < large < float(car.mu) * 9.81
    s = np.sin(0.4)
    assert large == pytest.approx(float(car.mu * 9.81 * magic_formula(jnp.float32(s), car))
                                  * s, rel=1e-3)
    # a wall closing across the car's path (the wall turned 0.4 rad right) scrubs as hard
    assert decel(0.0, left_dir=-0.4) == pytest.approx(large, rel=1e-3)
