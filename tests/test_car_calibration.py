"""The JAX car is car1-trb1: its constants match Debian's XML, both backends shift alike, and
it brakes as real TORCS does (measured: full brake from 99.1 km/h stops in 17.0 m, 1.28 s)."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import car as car_lib
from sim_track import gearbox
from torcs_bridge import protocol, scripted

DATA = Path("/usr/share/games/torcs")
XML = DATA / car_lib.CAR_XML
needs_xml = pytest.mark.skipif(not XML.is_file(), reason="Debian's torcs-data is not installed")

# real TORCS (lockstep, e-track-2's start straight): full brake from 99.1 km/h
TORCS_BRAKE_KMH, TORCS_STOP_M = 99.1, 17.0


def _num(root: ET.Element, path: str, name: str) -> float:
    sec = root
    for part in path.split("/"):
        sec = next(s for s in sec.findall("section") if s.get("name") == part)
    return float(next(a for a in sec.findall("attnum") if a.get("name") == name).get("val"))


@needs_xml
def test_gear_ratios_equal_car1_trb1s():
    root = ET.parse(XML).getroot()
    gears = [_num(root, f"Gearbox/gears/{g}", "ratio") for g in range(1, 7)]
    final = _num(root, "Rear Differential", "ratio")
    car = car_lib.default_car()
    np.testing.assert_allclose(np.asarray(car.gear_ratios), np.float32(np.array(gears) * final))
    np.testing.assert_allclose(np.asarray(car.gear_ratios),
                               [13.5, 8.55, 6.3, 4.95, 4.05, 3.465], rtol=1e-6)


@needs_xml
def test_shipped_constants_still_match_the_xml():
    root = ET.parse(XML).getroot()
    assert _num(root, "Car", "mass") == car_lib.MASS_KG
    assert _num(root, "Car", "initial fuel") == car_lib.FUEL_L
    assert _num(root, "Car", "front-rear weight repartition") == car_lib.FRONT_WEIGHT
    assert _num(root, "Car", "GC height") == car_lib.CG_HEIGHT_M
    assert _num(root, "Engine", "revs limiter") == car_lib.REV_LIMIT_RPM
    assert _num(root, "Engine", "revs maxi") == car_lib.REVS_MAX_RPM
    assert _num(root, "Engine", "tickover") == car_lib.IDLE_RPM
    pts = [(_num(root, f"Engine/data points/{i}", "rpm"), _num(root, f"Engine/data points/{i}",
            "Tq")) for i in range(1, 12)]
    assert pts == list(zip(car_lib.TORQUE_RPM, car_lib.TORQUE_NM, strict=True))
    assert [_num(root, f"Gearbox/gears/{g}", "efficiency") for g in range(1, 7)] == \
        list(car_lib.GEAR_EFF)
    assert _num(root, "Gearbox", "shift time") == car_lib.SHIFT_TIME_S
    assert _num(root, "Steer", "steer lock") == car_lib.STEER_LOCK_DEG
    assert _num(root, "Steer", "max steer speed") == car_lib.STEER_SPEED_DEG_S
    assert _num(root, "Front Axle", "xpos") == car_lib.FRONT_AXLE_X
    assert _num(root, "Rear Axle", "xpos") == car_lib.REAR_AXLE_X
    for wheel, tyre in (("Front Right Wheel", car_lib.FRONT_TYRE),
                        ("Rear Left Wheel", car_lib.REAR_TYRE)):
        assert _num(root, wheel, "rim diameter") == car_lib.RIM_IN
        assert _num(root, wheel, "tire width") / 1000 == tyre[0]
        assert _num(root, wheel, "tire height-width ratio") == tyre[1]
        assert _num(root, wheel, "mu") == car_lib.TYRE_MU
        assert _num(root, wheel, "stiffness") == car_lib.WHEEL_STIFFNESS
    assert _num(root, "Brake System", "max pressure") * 1e3 == car_lib.MAX_PRESSURE_PA
    assert _num(root, "Brake System", "front-rear brake repartition") == \
        car_lib.BRAKE_FRONT_SHARE
    assert _num(root, "Car", "body length") == car_lib.BODY_LENGTH_M
    assert _num(root, "Car", "body width") == car_lib.BODY_WIDTH_M
    assert _num(root, "Car", "mass repartition coefficient") == car_lib.MASS_REPARTITION
    assert _num(root, "Rear Right Wheel", "dynamic friction") / 100 == car_lib.DYNAMIC_FRICTION
    assert _num(root, "Aerodynamics", "Cx") == car_lib.CX
    assert _num(root, "Aerodynamics", "front area") == car_lib.FRONT_AREA
    car = car_lib.default_car()
    assert float(car.mass) == pytest.approx(1244.0)
    assert float(car.wheel_radius) == pytest.approx(0.2286 + 0.099)  # 0.3276 m (TORCS: 0.3266
    assert float(car.wheel_radius_front) == pytest.approx(0.2286 + 0.102)  # .. 0.3306 measured)
    assert float(car.rev_limit) == pytest.approx(9152 * math.pi / 30)
    assert float(car.steer_lock) == pytest.approx(0.3665, abs=1e-4)  # the SCR notes' 0.366


def test_both_backends_pick_the_same_gear_for_the_same_speed():
    kmh = np.concatenate([np.linspace(0.0, 260.0, 2601), np.array(gearbox.GEAR_UP_KMH),
                          np.nextafter(np.array(gearbox.GEAR_UP_KMH), 1e9)])
    jax_car = np.asarray(jax.vmap(lambda v: car_lib._gear(jnp.int32(1), v / 3.6,
                                                          car_lib.default_car()))(
        jnp.asarray(kmh, jnp.float32)))
    f32 = np.float32(kmh).astype(np.float64)  # the JAX car's own float32 speeds
    pool = np.array([scripted.gear_for(v) for v in f32])  # what the TORCS pool sends
    np.testing.assert_array_equal(jax_car, pool)
    np.testing.assert_array_equal(protocol.auto_gear(f32), pool)
    assert protocol.GEAR_UP_KMH is gearbox.GEAR_UP_KMH  # defined once
    assert pool.min() == 1 and pool.max() == 6 and np.all(np.diff(pool[:2601]) >= 0)


def test_gearbox_hysteresis_rule_is_one_rule_for_floats_numpy_and_jax():
    kmh = np.concatenate([np.linspace(0.0, 200.0, 801), np.array(gearbox.GEAR_UP_KMH) - 3.0,
                          np.nextafter(np.array(gearbox.GEAR_UP_KMH) - 3.0, -1e9)])
    f32 = np.float32(kmh)
    jax_gears = jax.jit(jax.vmap(lambda v, c, car: car_lib._gear(c, v / 3.6, car),
                                 in_axes=(0, None, None)))
    for margin in (0.0, 3.0):
        for cur in range(1, gearbox.N_GEARS + 1):
            floats = np.array([gearbox.gear_for_float(float(v), cur, margin) for v in f32])
            np.testing.assert_array_equal(
                gearbox.gear_for(f32, current=np.full(f32.shape, cur), down_margin_kmh=margin),
                floats)
            car = car_lib.default_car(gear_down_margin_kmh=margin)
            jax_car = jax_gears(jnp.asarray(f32), jnp.int32(cur), car)
            np.testing.assert_array_equal(np.asarray(jax_car), floats)
            if margin == 0.0:  # no hysteresis: the current gear does not matter
                np.testing.assert_array_equal(floats, gearbox.gear_for(f32))
    g = gearbox.gear_for_float
    assert (g(50.1, 1, 3.0), g(48.0, 2, 3.0), g(46.9, 2, 3.0), g(46.9, 3, 3.0)) == (2, 2, 1, 1)
    assert g(120.0, 1, 3.0) == 4  # up: to the speed's gear at once


@jax.jit
def _hold_pedals(car: car_lib.CarParams) -> jax.Array:
    """Speed (km/h) after 14 s from rest at accel 1.0 and a 2.1 % brake."""
    st = car_lib.car_at_rest(0.0, 0.0, 0.0, car)
    a, dt = jnp.array([0.0, 1.0, 0.021], jnp.float32), jnp.float32(0.02)

    def body(st, _):
        return car_lib.car_step(st, a, car, dt), None

    st, _ = jax.lax.scan(body, st, None, length=700)
    return st.u * 3.6


def test_gearbox_hysteresis_frees_the_car_held_at_a_shift_threshold():
    """Full throttle and a 2.1 % brake: without hysteresis the 0.15 s without drive of the
    2-3 shift costs more than the car gains over 80 km/h and it hunts there (real TORCS
    passed it in one run, sim_vs_torcs); 3 km/h of hysteresis lets it through."""
    held, free = (float(_hold_pedals(car_lib.default_car(gear_down_margin_kmh=m)))
                  for m in (0.0, 3.0))
    assert 78.0 < held < 82.0
    assert free > 105.0


def test_braking_from_100_kmh_stops_within_the_calibrated_distance():
    car = car_lib.default_car()
    u0 = TORCS_BRAKE_KMH / 3.6
    st = car_lib.car_at_rest(0.0, 0.0, 0.0, car).replace(
        u=jnp.float32(u0), gear=gearbox.gear_for(jnp.float32(TORCS_BRAKE_KMH), xp=jnp),
        shift=jnp.float32(0.0))
    a = jnp.asarray([0.0, 0.0, 1.0], jnp.float32)

    def body(s, _):
        s = car_lib.car_step(s, a, car, jnp.float32(0.02))
        return s, s.u

    st, us = jax.lax.scan(body, st, None, length=150)
    us = np.asarray(us)
    stop_t = 0.02 * (int(np.argmax(us == 0.0)) + 1)
    assert us[-1] == 0.0
    assert float(st.x) == pytest.approx(TORCS_STOP_M, rel=0.10)  # the 10 %
    assert stop_t == pytest.approx(1.28, rel=0.10)
    assert np.all(np.asarray(st.wheel_spin) == 0.0)  # locked, as TORCS's wheels


def _weave_speed(car: car_lib.CarParams, amp: float, half: int = 5, seconds: float = 11.5
                 ) -> float:
    """km/h after ``seconds`` of accel 0.9 from rest with a steer square wave of +/-amp."""
    n = int(seconds / 0.02)
    steer = np.where((np.arange(n) // half) % 2 == 0, amp, -amp)
    acts = jnp.asarray(np.stack([steer, np.full(n, 0.9), np.zeros(n)], 1), jnp.float32)

    def body(s, a):
        return car_lib.car_step(s, a, car, jnp.float32(0.02)), None

    st, _ = jax.lax.scan(body, car_lib.car_at_rest(0.0, 0.0, 0.0, car), acts)
    return 3.6 * float(st.u)


def test_tyre_slip_is_off_by_default_and_costs_nothing_in_a_straight_line():
    car = car_lib.default_car(gear_down_margin_kmh=3.0)
    scrub = car_lib.with_tyre_slip(car)
    assert not car.tyre_slip and scrub.tyre_slip
    assert float(scrub.cornering_stiffness) == car_lib.CORNERING_STIFFNESS > 0.0
    assert float(scrub.yaw_lag) == pytest.approx(car_lib.YAW_LAG)
    assert _weave_speed(scrub, 0.0) == _weave_speed(car, 0.0)  # bitwise: no steer, no scrub
    off = car_lib.with_tyre_slip(scrub, on=False)
    assert _weave_speed(off, 0.6) == _weave_speed(car, 0.6)


def test_tyre_slip_makes_a_weaving_steer_cost_speed_as_in_torcs():
    """Real TORCS (sim_vs_torcs, weaving): +/-0.6 every 5 steps at accel 0.9 leaves the car at
    139 km/h after 11.5 s against 161 without the wave; the default JAX car loses ~7 km/h."""
    car = car_lib.default_car(gear_down_margin_kmh=3.0)
    scrub = car_lib.with_tyre_slip(car)
    straight = _weave_speed(car, 0.0)
    assert straight - _weave_speed(car, 0.6) < 10.0
    assert 15.0 < straight - _weave_speed(scrub, 0.6) < 30.0


def test_brake_lock_stops_a_car_under_throttle_as_torcs_does():
    """Real TORCS (lockstep, 90.6 km/h, accel 0.95 and brake 0.8): 17 km/h after 1 s; the
    default car's brake stops at the grip and the throttle still subtracts (30 km/h)."""
    def after_1s(car: car_lib.CarParams) -> float:
        st = car_lib.car_at_rest(0.0, 0.0, 0.0, car).replace(
            u=jnp.float32(90.6 / 3.6), gear=jnp.int32(2), shift=jnp.float32(0.0))
        a = jnp.asarray([0.0, 0.95, 0.8], jnp.float32)
        st, _ = jax.lax.scan(lambda s, _: (car_lib.car_step(s, a, car, jnp.float32(0.02)),
                                           None), st, None, length=50)
        return 3.6 * float(st.u)

    car = car_lib.default_car()
    assert after_1s(car) > 25.0
    assert 10.0 < after_1s(car_lib.with_tyre_slip(car)) < 20.0
