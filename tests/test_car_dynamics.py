"""The JAX car's dynamic bicycle (``sim_track.car.with_dynamics``): off by default; TORCS's
own yaw inertia and magic formula; a circle at low speed as the kinematic car drives it,
a spin under full throttle out of a slow corner, an axle that slides when its wheels spin."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import car as car_lib
from tests.test_car_calibration import XML, _num, needs_xml

DT = jnp.float32(0.02)


def _drive(car: car_lib.CarParams, action: tuple[float, float, float], n: int,
           kmh: float, gear: int = 1) -> car_lib.CarState:
    """n steps of a constant action from kmh straight ahead in ``gear``."""
    st = car_lib.car_at_rest(0.0, 0.0, 0.0, car).replace(
        u=jnp.float32(kmh / 3.6), gear=jnp.int32(gear), shift=jnp.float32(0.0))
    a = jnp.asarray(action, jnp.float32)
    step = jax.jit(lambda s: car_lib.car_step(s, a, car, DT))
    for _ in range(n):
        st = step(st)
    return st


@needs_xml
def test_the_dynamic_constants_are_torcs_own():
    root = ET.parse(XML).getroot()
    length, width = _num(root, "Car", "body length"), _num(root, "Car", "body width")
    k = _num(root, "Car", "mass repartition coefficient")
    iz = _num(root, "Car", "mass") * (width ** 2 + k ** 2 * length ** 2) / 12.0  # car.cpp
    car = car_lib.default_car()
    assert float(car.yaw_inertia) == pytest.approx(iz, rel=1e-6)
    r = _num(root, "Front Right Wheel", "dynamic friction") / 100.0
    assert float(car.tyre_c) == pytest.approx(2.0 - math.asin(r) * 2.0 / math.pi, rel=1e-6)
    assert float(car.tyre_ca) == _num(root, "Rear Right Wheel", "stiffness")
    s = jnp.linspace(0.0, 1.5, 1501)
    f = np.asarray(car_lib.magic_formula(s, car))
    assert 0.2 < float(s[np.argmax(f)]) < 0.3 and f.max() == pytest.approx(1.0, abs=1e-4)
    assert f[1] / float(s[1]) == pytest.approx(float(car.tyre_ca), rel=0.01)  # slope Ca


def test_off_by_default_and_exclusive_with_the_tyre_slip():
    car = car_lib.default_car()
    assert not car.dynamic and car_lib.with_dynamics(car).dynamic
    with pytest.raises(ValueError, match="choose tyre_slip or dynamic"):
        car_lib.with_dynamics(car_lib.with_tyre_slip(car))
    a = (0.3, 0.5, 0.0)
    off = car_lib.with_dynamics(car_lib.with_dynamics(car), on=False)
    assert float(_drive(off, a, 100, 40.0).yaw) == float(_drive(car, a, 100, 40.0).yaw)


def test_a_slow_circle_follows_the_steer_and_slips_sideways():
    car = car_lib.default_car()
    dyn = car_lib.with_dynamics(car)
    st = _drive(dyn, (0.2, 0.12, 0.0), 300, 30.0)
    kin = _drive(car, (0.2, 0.12, 0.0), 300, 30.0)
    r_kin = float(st.u) * math.tan(float(st.wheel_angle)) / float(car.wheelbase)
    assert float(st.yaw_rate) == pytest.approx(r_kin, rel=0.2)
    assert float(st.yaw_rate) == pytest.approx(float(kin.yaw_rate), rel=0.2)
    assert abs(float(st.v)) > 0.01  # speedY is not 0 in a turn


def test_full_throttle_out_of_a_slow_corner_spins_the_dynamic_car_only():
    """TORCS (an agent's trace on Aalborg, corner 1's exit at ~50 km/h): accel 0.96 with
    full steer left turns the car 46 deg off the track's axis with speedY 21 km/h, the
    rear wheels spinning (rpm 9,442); the kinematic car cannot spin."""
    def max_sideslip_deg(car: car_lib.CarParams, accel: float) -> float:
        return max(abs(math.degrees(math.atan2(float(s.v), float(s.u))))
                   for s in (_drive(car, (1.0, accel, 0.0), n, 30.0) for n in (20, 40, 60)))

    dyn = car_lib.with_dynamics(car_lib.default_car())
    assert max_sideslip_deg(dyn, 1.0) > 25.0
    assert max_sideslip_deg(dyn, 0.2) < 12.0
    assert max_sideslip_deg(car_lib.default_car(), 1.0) < 12.0


def test_an_axle_that_spins_or_locks_keeps_only_the_sliding_lateral_force():
    """The combined slip rule: the longitudinal share x leaves sqrt(1 - x^2) of the lateral
    force; at x >= 1 the axle slides, with TORCS's slip vector (1, sin alpha) / s (its
    magic formula on s in [1, sqrt 2] taken as a line within 0.25 %)."""
    car = car_lib.default_car()
    slide_mf = car_lib.sliding_formula(car)
    grip, alpha = jnp.float32(10_000.0), jnp.float32(0.1)
    sin_a = jnp.sin(alpha)
    free = float(car_lib._axle_lateral(grip, sin_a, jnp.float32(0.0), car, slide_mf))
    assert free == pytest.approx(10_000.0 * float(car_lib.magic_formula(sin_a, car)))
    half = float(car_lib._axle_lateral(grip, sin_a, jnp.float32(0.6), car, slide_mf))
    assert half == pytest.approx(0.8 * free, rel=1e-5)
    s = math.sqrt(1.0 + math.sin(0.1) ** 2)
    slide = 10_000.0 * float(car_lib.magic_formula(jnp.float32(s), car)) * math.sin(0.1) / s
    for x in (1.0, 2.5):
        assert float(car_lib._axle_lateral(grip, sin_a, jnp.float32(x), car, slide_mf)) == \
            pytest.approx(slide, rel=3e-3)
    assert slide < 0.2 * free
    t = np.linspace(0.0, 1.0, 201, dtype=np.float32)  # sin^2 alpha over its range
    exact = np.asarray(car_lib.magic_formula(jnp.sqrt(1.0 + jnp.asarray(t)), car))
    line = float(slide_mf[0]) + t * float(slide_mf[1])
    assert np.max(np.abs(exact - line)) < 0.0026
    assert float(car_lib._axle_lateral(grip, -sin_a, jnp.float32(0.0), car, slide_mf)) == -free


def _decelerations(car: car_lib.CarParams, n: int) -> list[float]:
    """m/s^2 of deceleration in each of n steps of full brake after 50 steps of coasting
    from 100 km/h in fourth gear."""
    st = _drive(car, (0.0, 0.0, 0.0), 50, 100.0, gear=4)
    step = jax.jit(lambda s: car_lib.car_step(s, jnp.asarray([0.0, 0.0, 1.0]), car, DT))
    out = []
    for _ in range(n):
        nxt = step(st)
        out.append(float(st.u - nxt.u) / float(DT))
        st = nxt
    return out


def test_the_dynamic_cars_tyre_force_follows_a_pedal_with_torcs_onset():
    """TORCS covers 55-78 % of a pedal change in the first 0.02 s step (issue 13's notes):
    the dynamic car's force lag puts its first braking step in that range, settled by the
    third; the kinematic car brakes in full at once and keeps no force state."""
    dyn = car_lib.with_dynamics(car_lib.default_car())
    d = _decelerations(dyn, 4)
    coast = float(_drive(dyn, (0.0, 0.0, 0.0), 50, 100.0, gear=4).u
                  - _drive(dyn, (0.0, 0.0, 0.0), 51, 100.0, gear=4).u) / float(DT)
    onset = (d[0] - coast) / (d[3] - coast)
    assert 0.55 <= onset <= 0.78
    assert d[2] == pytest.approx(d[3], rel=0.02)
    kin = car_lib.default_car()
    k = _decelerations(kin, 2)
    assert k[0] == pytest.approx(k[1], rel=0.02)
    assert car_lib.car_at_rest(0.0, 0.0, 0.0, kin).f_long is None
    with pytest.raises(ValueError, match="CarState.f_long"):  # a kinematic car's state
        car_lib.car_step(car_lib.car_at_rest(0.0, 0.0, 0.0, kin), jnp.zeros(3), dyn, DT)
