"""A planar car with a grip limit (so it can slide), an automatic gearbox and wheel speeds.

Model (per 0.02 s step, semi-implicit Euler), in the car frame (u forward, v to the left):

- Steering: wheel angle ``delta = steer * steer_lock``; body yaw rate follows the kinematic
  bicycle ``r = u * tan(delta) / wheelbase``, limited by front grip to
  ``yaw_grip * a_lat_max / u`` (``yaw_grip`` > 1 lets the tail step out a little).
- Grip: the tyres can give ``a_grip = mu * (g + downforce * u^2 / mass)``; braking/driving
  use it first (friction circle), the rest ``a_lat_max`` is left for cornering. Holding the
  kinematic path needs ``a_req = u * r - v / slip_tau``; the tyres give
  ``clip(a_req, +/-a_lat_max)``, so ``dv/dt = a_lat - u * r``: a too-fast corner slides
  outwards (``v``, hence speedY, non-zero) and the path radius grows past the kinematic one.
- Drive: engine force ``accel * min(torque_max * ratio / wheel_radius, power_max / u)`` at
  the driven (rear) wheels, cut above ``rev_limit``, limited by rear grip (the excess spins
  the rear wheels); brakes ``brake * brake_decel``; aerodynamic drag ``drag * u^2``, rolling
  resistance ``rolling * g``. The car never reverses (gear >= 1, u >= 0).
- Surface: ``car_step(..., off_road=True)`` (the env passes |trackPos| > 1 of the previous
  step) uses ``mu_offroad`` and ``rolling_offroad`` instead of ``mu`` and ``rolling``: the
  road's asphalt against the grass beside it, scaled as TORCS does (see ``default_car``).
- Gearbox: automatic, 6 forward gears; shift up above ``shift_up`` x rev limit, down when
  the lower gear would be below ``shift_down`` x rev limit.
- Engine speed ``omega = max(idle, rear wheel speed * ratio)`` (rad/s); SCR reports
  ``rpm = 10 * omega``. Wheel spin velocities (rad/s, order FR, FL, RR, RL as TORCS) come
  from the speed of each wheel's contact point, plus drive slip on the rear ones.

Constants are a TORCS car1-trb1-like set (mass, wheelbase, steer lock 0.366 rad, gear
ratios, power) simplified; they are data in ``CarParams`` so they may vary per env.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

G = 9.81


@struct.dataclass
class CarParams:
    """Car constants (SI units); every field is an array so params can be vmapped."""

    mass: jax.Array
    wheelbase: jax.Array
    half_track: jax.Array
    steer_lock: jax.Array
    wheel_radius: jax.Array
    gear_ratios: jax.Array  # [6] overall ratios (gearbox x final drive), gears 1..6
    torque_max: jax.Array
    power_max: jax.Array
    rev_limit: jax.Array
    idle: jax.Array
    shift_up: jax.Array
    shift_down: jax.Array
    brake_decel: jax.Array
    mu: jax.Array
    mu_offroad: jax.Array
    downforce: jax.Array
    drag: jax.Array
    rolling: jax.Array
    rolling_offroad: jax.Array
    slip_tau: jax.Array
    rear_weight: jax.Array
    spin_gain: jax.Array
    yaw_grip: jax.Array


# Off-road surface, from TORCS 1.3.7's own data and physics. simuv2's wheel.cpp
# (SimWheelUpdateForce) multiplies the tyre grip by the surface's "friction" (kFriction) and
# makes the rolling-resistance force load * "rolling resistance" (kRollRes). Surfaces
# (Debian torcs-data, /usr/share/games/torcs/):
# - road: tracks/road/aalborg/aalborg.xml, Main Track surface "asphalt-aa-bw1": friction
#   1.2, rolling resistance 0.001 (alpine-1.xml's "gasphalt4": the same 1.2 / 0.001);
# - grass: data/tracks/surfaces.xml "grass": friction 0.4, rolling resistance 0.01, the same
#   as aalborg.xml's "grass-aa" (its other verges: "grass-2-aa-bw1-l" 0.6 / 0.01, sides of
#   "asphalt-aa-1-l" 1.2 / 0.001 and curbs "curb-aa-bw-*" 1.4 / 0.0025; alpine-1.xml's
#   borders "g-grass3-l" 1.0 / 0.005).
# The JAX car's mu and rolling are its on-asphalt values, so off the road it gets
# mu * 0.4 / 1.2 and rolling + (0.01 - 0.001) (TORCS's rolling force is linear in kRollRes).
ROAD_FRICTION, ROAD_ROLLRES = 1.2, 0.001
GRASS_FRICTION, GRASS_ROLLRES = 0.4, 0.01
MU, ROLLING = 1.25, 0.015
MU_OFFROAD = MU * GRASS_FRICTION / ROAD_FRICTION  # 0.4167
ROLLING_OFFROAD = ROLLING + (GRASS_ROLLRES - ROAD_ROLLRES)  # 0.024


def default_car(**overrides: float) -> CarParams:
    """car1-trb1-like constants; keyword overrides replace fields (see :class:`CarParams`)."""
    f = lambda v: jnp.asarray(v, dtype=jnp.float32)  # noqa: E731
    base = dict(
        mass=1150.0, wheelbase=2.6, half_track=0.8, steer_lock=0.366, wheel_radius=0.33,
        gear_ratios=[3.82 * 4.5, 2.15 * 4.5, 1.56 * 4.5, 1.21 * 4.5, 0.97 * 4.5, 0.8 * 4.5],
        torque_max=500.0, power_max=330_000.0, rev_limit=940.0, idle=94.2,
        shift_up=0.92, shift_down=0.55, brake_decel=14.0, mu=MU, mu_offroad=MU_OFFROAD,
        downforce=2.2, drag=0.42, rolling=ROLLING, rolling_offroad=ROLLING_OFFROAD,
        slip_tau=0.05, rear_weight=0.55, spin_gain=0.4, yaw_grip=1.15,
    )
    unknown = set(overrides) - set(base)
    if unknown:
        raise ValueError(f"unknown car constant(s) {sorted(unknown)}; allowed: {sorted(base)}")
    base.update(overrides)
    return CarParams(**{k: f(v) for k, v in base.items()})


@struct.dataclass
class CarState:
    """Pose (m, rad), car-frame velocity (m/s), yaw rate (rad/s), gear, engine and wheels."""

    x: jax.Array
    y: jax.Array
    yaw: jax.Array
    u: jax.Array
    v: jax.Array
    yaw_rate: jax.Array
    gear: jax.Array
    omega: jax.Array
    wheel_spin: jax.Array  # [4] rad/s: FR, FL, RR, RL


def car_at_rest(x: jax.Array, y: jax.Array, yaw: jax.Array, car: CarParams) -> CarState:
    """A car standing still at a pose, first gear, engine idling."""
    z = jnp.zeros((), jnp.float32)
    return CarState(x=jnp.asarray(x, jnp.float32), y=jnp.asarray(y, jnp.float32),
                    yaw=jnp.asarray(yaw, jnp.float32), u=z, v=z, yaw_rate=z,
                    gear=jnp.ones((), jnp.int32), omega=car.idle + z,
                    wheel_spin=jnp.zeros((4,), jnp.float32))


def _gear(gear: jax.Array, u: jax.Array, car: CarParams) -> jax.Array:
    """Automatic gearbox with hysteresis (gears 1..6)."""
    n = car.gear_ratios.shape[0]
    wheel = u / car.wheel_radius
    ratio = car.gear_ratios[gear - 1]
    lower = car.gear_ratios[jnp.maximum(gear - 2, 0)]
    up = (wheel * ratio > car.shift_up * car.rev_limit) & (gear < n)
    down = (wheel * lower < car.shift_down * car.rev_limit) & (gear > 1)
    return jnp.where(up, gear + 1, jnp.where(down, gear - 1, gear))


def car_step(st: CarState, action: jax.Array, car: CarParams, dt: jax.Array,
             off_road: jax.Array | bool = False) -> CarState:
    """Advance the car by ``dt`` under a clipped action (steer, accel, brake); ``off_road``
    (bool) selects the off-road grip and rolling resistance."""
    steer, accel, brake = action[0], action[1], action[2]
    mu = jnp.where(off_road, car.mu_offroad, car.mu)
    rolling = jnp.where(off_road, car.rolling_offroad, car.rolling)
    u, v = st.u, st.v
    gear = _gear(st.gear, u, car)
    ratio = car.gear_ratios[gear - 1]
    wheel = u / car.wheel_radius
    omega_drive = wheel * ratio
    f_engine = jnp.minimum(car.torque_max * ratio / car.wheel_radius,
                           car.power_max / jnp.maximum(u, 1.0))
    f_engine = jnp.where(omega_drive < car.rev_limit, accel * f_engine, 0.0)
    a_grip = mu * (G + car.downforce * u * u / car.mass)
    a_drive_req = f_engine / car.mass
    a_drive = jnp.minimum(a_drive_req, car.rear_weight * a_grip)
    a_brake = jnp.minimum(brake * car.brake_decel, a_grip)
    a_resist = car.drag * u * u / car.mass + rolling * G * (u > 0.0)
    a_long_tyre = jnp.abs(a_drive - a_brake)
    a_lat_max = jnp.sqrt(jnp.maximum(a_grip * a_grip - a_long_tyre * a_long_tyre, 0.0))

    delta = steer * car.steer_lock
    r_max = car.yaw_grip * a_lat_max / jnp.maximum(u, 1.0)
    r = jnp.clip(u * jnp.tan(delta) / car.wheelbase, -r_max, r_max)
    a_req = u * r - v / jnp.maximum(car.slip_tau, dt)
    a_lat = jnp.clip(a_req, -a_lat_max, a_lat_max)
    du = a_drive - a_brake - a_resist + v * r
    dv = a_lat - u * r
    u_new = jnp.maximum(u + dt * du, 0.0)
    v_new = v + dt * dv
    v_new = jnp.where(u_new + jnp.abs(v_new) < 1e-3, 0.0, v_new)
    yaw = st.yaw + dt * r
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x = st.x + dt * (u_new * c - v_new * s)
    y = st.y + dt * (u_new * s + v_new * c)

    spin = car.spin_gain * jnp.maximum(a_drive_req - a_drive, 0.0)  # m/s of extra slip
    lock = jnp.clip((brake * car.brake_decel - a_grip) / car.brake_decel, 0.0, 1.0)
    side = r * car.half_track
    contact = jnp.stack([u_new + side, u_new - side, u_new + side, u_new - side])
    driven = jnp.array([0.0, 0.0, 1.0, 1.0], jnp.float32)
    wheel_spin = jnp.maximum(contact + driven * spin, 0.0) * (1.0 - lock) / car.wheel_radius
    omega = jnp.maximum(car.idle, (u_new + spin) / car.wheel_radius * ratio)
    omega = jnp.minimum(omega, car.rev_limit * 1.02)
    return CarState(x=x, y=y, yaw=yaw, u=u_new, v=v_new, yaw_rate=r, gear=gear, omega=omega,
                    wheel_spin=wheel_spin)
