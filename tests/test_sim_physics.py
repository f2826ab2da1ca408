"""Car physics: straight line, steady circle, braking, grip limit, gearbox, wheel speeds."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import gearbox
from sim_track.car import car_at_rest, car_step, default_car

DT = jnp.float32(0.02)


def _drive(car, state, action, n):
    """Run n steps under a constant action; return the stacked states."""
    act = jnp.asarray(action, jnp.float32)

    def body(s, _):
        s = car_step(s, act, car, DT)
        return s, s

    return jax.lax.scan(body, state, None, length=n)[1]


def _moving(car, u, yaw=0.0):
    """A car at speed u in the shared gearbox's gear for it, not shifting."""
    return car_at_rest(0.0, 0.0, yaw, car).replace(
        u=jnp.float32(u), gear=gearbox.gear_for(3.6 * jnp.float32(u), xp=jnp),
        shift=jnp.float32(0.0))


def test_straight_line_at_constant_speed():
    car = default_car(drag=0.0, rolling=0.0, engine_brake=0.0)
    tr = _drive(car, _moving(car, 20.0, yaw=0.3), [0.0, 0.0, 0.0], 250)
    np.testing.assert_allclose(np.asarray(tr.u), 20.0, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(tr.yaw), 0.3, atol=1e-7)
    dist = np.hypot(np.asarray(tr.x[-1]), np.asarray(tr.y[-1]))
    assert dist == pytest.approx(20.0 * 250 * 0.02, rel=1e-5)
    assert np.arctan2(tr.y[-1], tr.x[-1]) == pytest.approx(0.3, abs=1e-6)
    assert np.abs(np.asarray(tr.v)).max() == 0.0


def test_constant_steer_traces_the_kinematic_circle():
    car = default_car(drag=0.0, rolling=0.0, engine_brake=0.0, understeer=0.0)
    steer = 0.5
    radius = float(car.wheelbase / np.tan(steer * car.steer_lock))  # of the rear axle
    l_r = float((1.0 - car.rear_weight) * car.wheelbase)  # centre of mass to rear axle
    u = 6.0  # slow: the grip limit is far away
    n = int(2 * np.pi * radius / u / 0.02)
    tr = _drive(car, _moving(car, u), [steer, 0.0, 0.0], n)
    x, y = np.asarray(tr.x), np.asarray(tr.y)
    # left turn from the origin heading +x: the rear axle (l_r behind) circles (-l_r, R),
    # the centre of mass at sqrt(R^2 + l_r^2) from it
    r = np.hypot(x + l_r, y - radius)
    assert np.abs(r - np.hypot(radius, l_r)).max() < 0.02 * radius
    assert np.hypot(x[-1], y[-1]) < 0.05 * radius  # back where it started
    # slow: the sideslip is the kinematic one, v = r l_r (to the inside)
    v_kin = u / radius * l_r
    np.testing.assert_allclose(np.asarray(tr.v)[20:], v_kin, rtol=0.05)


def test_braking_stops_the_car():
    car = default_car()
    tr = _drive(car, _moving(car, 30.0), [0.0, 0.0, 1.0], 400)
    u = np.asarray(tr.u)
    assert u[-1] == 0.0 and u.min() >= 0.0
    assert np.all(np.diff(u) <= 1e-6)
    stop = float(tr.x[-1])
    # locked wheels: mu g = 20 m/s^2 at rest, more with the downforce at speed (TORCS: 20-31)
    assert 30.0**2 / (2 * 25.0) < stop < 30.0**2 / (2 * 19.0)
    assert np.ptp(np.asarray(tr.x[-50:])) == 0.0  # stays stopped


def test_understeer_widens_the_circle_as_the_speed_squared():
    car = default_car(drag=0.0, rolling=0.0, engine_brake=0.0)
    assert float(car.understeer) > 0.0
    steer = 0.2
    radii = []
    for u in (6.0, 15.0):
        tr = _drive(car, _moving(car, u), [steer, 0.0, 0.0], 400)
        yaw_rate = np.diff(np.unwrap(np.asarray(tr.yaw)))[200:] / 0.02
        radii.append(u / yaw_rate.mean())  # of the rear axle's path, in the steady state
        want = float(car.wheelbase + car.understeer * u * u) / np.tan(steer * car.steer_lock)
        assert radii[-1] == pytest.approx(want, rel=0.01)
    assert radii[1] > 1.2 * radii[0]  # the same wheel angle turns less at speed


def test_grip_limit_makes_a_too_fast_corner_slide():
    car = default_car(understeer=0.0)  # the grip limit alone
    steer = 0.5
    kin_radius = float(car.wheelbase / np.tan(steer * car.steer_lock))
    slow = _drive(car, _moving(car, 5.0), [steer, 0.0, 0.0], 100)
    fast = _drive(car, _moving(car, 35.0), [steer, 0.0, 0.0], 50)
    assert np.abs(np.asarray(slow.v)).max() < 0.5  # within grip: a little sideslip
    v = np.asarray(fast.v)
    assert v.min() < -1.0  # slides to the outside (right) of a left turn
    # the path bends far less than the kinematic radius asks
    path_curv = np.abs(np.diff(np.unwrap(np.arctan2(np.diff(fast.y), np.diff(fast.x)))))
    path_radius = np.mean(np.hypot(np.diff(fast.x), np.diff(fast.y))[1:] / path_curv)
    assert path_radius > 3.0 * kin_radius
    a_lat = np.mean(np.asarray(fast.u[10:]) ** 2 / path_radius)
    assert a_lat < 1.5 * float(car.mu) * (9.81 + float(car.downforce) * 35.0**2 / 1150.0)


def test_gearbox_and_engine_speed():
    car = default_car()
    tr = _drive(car, car_at_rest(0.0, 0.0, 0.0, car), [0.0, 1.0, 0.0], 1500)
    gear = np.asarray(tr.gear)
    u = np.asarray(tr.u)
    assert gear[0] == 1 and gear[-1] >= 5
    # the shared rule picks each new gear from the speed at the start of the step; as in
    # TORCS, no new gear is taken while a shift is in progress (0.15 s, no drive)
    want = gearbox.gear_for(3.6 * u[:-1])
    changed = np.flatnonzero(gear[1:] != gear[:-1])
    assert len(changed) >= 4
    np.testing.assert_array_equal(gear[1:][changed], want[changed])
    shift = np.asarray(tr.shift)
    busy = shift[:-1] >= 0.02  # a shift still running through the whole next step
    assert np.all(gear[1:][busy] == gear[:-1][busy])
    free = ~busy & (np.arange(len(busy)) > 0)
    np.testing.assert_array_equal(gear[1:][free], want[free])
    omega = np.asarray(tr.omega)
    assert omega.min() >= float(car.idle) - 1e-3
    assert omega.max() <= float(car.revs_max) + 1e-3
    # the speed rule has no hysteresis: the car tops out where a 0.15 s shift without drive
    # drops it back below a threshold (TORCS: 140 km/h on e-track-2; here 170)
    assert 130.0 / 3.6 < u[-1] < 175.0 / 3.6
    spin = np.asarray(tr.wheel_spin)
    np.testing.assert_allclose(spin[:, 0], u / float(car.wheel_radius_front), rtol=1e-5)
    assert np.all(spin[10:50, 2] > 1.02 * spin[10:50, 0])  # rear wheels slip when launching


def test_wheel_speeds_in_a_turn():
    car = default_car(drag=0.0, rolling=0.0)
    tr = _drive(car, _moving(car, 6.0), [0.4, 0.0, 0.0], 20)
    fr, fl, rr, rl = np.asarray(tr.wheel_spin[-1])
    assert fr > fl and rr > rl  # outer (right) wheels of a left turn turn faster


def test_actions_are_clipped_by_the_env():
    from sim_track.env import SimTrackEnv

    env = SimTrackEnv()
    params = env.default_params("aalborg")
    obs, st = env.reset(jax.random.key(0), params)
    k = jax.random.key(1)
    step = jax.jit(env.step)
    a = step(k, st, jnp.array([5.0, 2.0, -1.0]), params)
    b = step(k, st, jnp.array([1.0, 1.0, 0.0]), params)
    np.testing.assert_array_equal(np.asarray(a[0]), np.asarray(b[0]))


def test_unknown_car_constant_is_an_error():
    with pytest.raises(ValueError, match="wheelbase"):
        default_car(wheel_base=2.0)


def test_a_shift_cuts_the_drive_for_exactly_its_time_and_defers_requests():
    from sim_track.car import _shift

    car = default_car()
    dt = jnp.float32(0.02)
    u_2nd = jnp.float32(60.0 / 3.6)  # the rule's gear: 2

    def at(gear: int, rem: float, u=u_2nd):
        st = _moving(car, float(u)).replace(gear=jnp.int32(gear), shift=jnp.float32(rem))
        return [float(x) for x in _shift(st, u, car, dt)]

    g, sh, drive = at(2, 0.0)  # in the rule's gear, no shift: full drive
    assert (g, sh, drive) == (2, 0.0, 1.0)
    g, sh, drive = at(1, 0.0)  # a request: the shift starts with the step
    assert g == 2 and drive == 0.0 and np.isclose(sh, 0.13)
    g, sh, drive = at(1, 0.05)  # a shift in progress: the request waits
    assert g == 1 and drive == 0.0 and np.isclose(sh, 0.03)
    g, sh, drive = at(2, 0.01)  # the shift ends mid-step: half a step of drive
    assert g == 2 and np.isclose(drive, 0.5) and sh == 0.0
    g, sh, drive = at(1, 0.01)  # ... or the next shift starts right there
    assert g == 2 and drive == 0.0 and np.isclose(sh, 0.14)


def test_the_wheels_turn_at_most_at_torcs_max_steer_speed():
    car = default_car()
    per_step = float(car.steer_speed) * 0.02  # 360 deg/s: 7.2 deg per 0.02 s step
    tr = _drive(car, _moving(car, 20.0), [1.0, 0.3, 0.0], 5)
    angle = np.asarray(tr.wheel_angle)
    np.testing.assert_allclose(angle[:2], [per_step, 2 * per_step], rtol=1e-5)
    np.testing.assert_allclose(angle[2:], float(car.steer_lock), rtol=1e-5)  # lock in 3 steps
    # bang-bang steering (+1, -1, ...) moves the wheels by one step's worth, not lock to lock
    st = _moving(car, 20.0)
    for k in range(40):
        st = car_step(st, jnp.asarray([1.0 if k % 2 == 0 else -1.0, 0.3, 0.0]), car, DT)
        assert -1e-6 <= float(st.wheel_angle) <= per_step + 1e-6
