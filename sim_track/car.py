"""A planar car calibrated to TORCS's car1-trb1: engine map, gearbox, load-dependent grip.

State (car frame: u forward, v to the left): pose x, y, yaw; u, v; yaw rate r; gear; the time
left in a gear shift; engine speed omega; the four wheel speeds. One step of ``dt``
(semi-implicit Euler):

- Gear: ``sim_track.gearbox.gear_for(3.6 u)``, the rule both backends use (from the current
  gear, with ``gear_down_margin_kmh`` of hysteresis, 0 by default). A gear change
  starts a shift of ``shift_time`` s during which the engine does not drive (TORCS's clutch),
  and, as in TORCS, the next gear request waits until that shift is over (``_shift``).
- Engine: ``w_e = max(idle, u / r_rear * ratio)``; full-throttle torque
  ``T_max(w_e) = torque_gain * interp(w_e, torque_omega, torque)`` (the XML's curve),
  ``T = T_max * (a * (1 + k_b) - k_b)`` with engine braking
  ``k_b = engine_brake * (w_e - idle) / (revs_max - idle)`` and ``a = 0`` above
  ``rev_limit`` (the limiter). Drive force ``F_d = T * ratio * eta / r_rear``.
- Grip (load dependent): downforce ``downforce * u^2`` (N) adds to the weight, so the total
  tyre force limit is ``F_grip = mu * (m g + downforce * u^2)``. The rear (driven) tyres carry
  ``N_r = rear_weight * m g + rear_downforce * u^2 + cg_height / wheelbase * F_d`` (static,
  aero, and the load transferred by the drive itself), so traction is
  ``F_d <= mu * N_r``, solved in closed form. Brakes: ``brake * brake_force`` (N), at most
  ``F_grip`` (full brake locks the wheels in TORCS; the measured deceleration is what ``mu``
  is fitted to). Resistance: ``drag * u^2 + rolling * m g``. The car never reverses.
- Friction circle: the lateral force left is ``sqrt(F_grip^2 - F_long^2)``, as an
  acceleration ``a_lat_max``.
- Steering and slip: the wheel angle ``delta`` moves towards ``steer * steer_lock`` by at most
  ``steer_speed * dt`` per step (TORCS's max steer speed); yaw rate from the bicycle,
  ``r = u tan(delta) / (wheelbase + understeer * u^2)`` (a linear understeer gradient), at most
  ``yaw_grip * a_lat_max / u``. Sideslip: in grip
  the velocity relaxes (time constant ``slip_tau``) to the linear-tyre steady state
  ``v* = r * (l_r - slip_gain * u^2)`` (``l_r`` the rear axle's distance, from the weight
  split), so speedY is never identically 0 in a turn; the tyres give
  ``a_lat = clip(u r + (v* - v) / slip_tau, +/- a_lat_max)`` and ``dv/dt = a_lat - u r``: a
  too-fast corner slides out and the path radius grows past the kinematic one. Forward:
  ``du/dt = (F_long - F_resist - F_scrub) / m + (v - v*) r`` (only a slide beyond the
  steady sideslip trades lateral for forward speed; the steered front tyres' drag that
  balances ``v* r`` in a real car is not modelled; ``F_scrub`` is 0 but with tyre slip).
- Tyre slip (optional, the static switch ``tyre_slip``: ``with_tyre_slip``; off in
  ``default_car``): the yaw rate lags the bicycle's, ``r += (r_kin - r) * min(1, dt /
  (yaw_lag * u))``; the front tyres, at the slip angle ``alpha = |delta - atan(r (wheelbase
  + understeer u^2) / u)|`` between the wheels and the steer that yaw rate needs, drag
  ``F_scrub = min(C N_f alpha, mu N_f) sin(alpha)`` (``C`` the ``cornering_stiffness``,
  ``N_f`` the front load): a weaving steer costs speed, as in TORCS; and the brake force is
  not capped at the grip before the drive is subtracted (``F_long = clip(F_d - brake *
  brake_force, +/- F_grip)``), so a pedal above the grip locks the wheels under throttle too.
- Dynamic bicycle (optional, the static switch ``dynamic``: ``with_dynamics``; off in
  ``default_car``, exclusive with the tyre slip): the yaw rate and sideslip come from the
  axles' lateral forces instead of the kinematic bicycle. With ``a``, ``b`` the CG's
  distances to the front and rear axles, slip angles ``alpha_f = delta - atan2(v + a r, u)``,
  ``alpha_r = -atan2(v - b r, u)`` and axle loads ``N`` (static, aero, the longitudinal load
  transfer), each axle gives ``F_y = mu N MF(|sin alpha|) sqrt(1 - x^2) sign(alpha)`` with
  ``MF`` TORCS's magic formula (``magic_formula``) and ``x`` the axle's longitudinal force
  over its grip (the rear's drive and brake, the front's brake); at ``x >= 1`` its wheels
  spin or lock and it slides with ``mu N MF(s) sin(alpha) / s``, ``s = sqrt(1 + sin^2
  alpha)`` (on s in [1, sqrt 2] MF is taken as the line through its ends, within 0.25 %:
  ``sliding_formula``). Then ``m (dv/dt + u r) = F_yf cos(delta) + F_yr``, ``I_z dr/dt = a F_yf
  cos(delta) - b F_yr`` and ``du/dt`` gains ``v r - F_yf sin(delta) / m``, integrated in
  ``DYN_SUBSTEPS`` Euler substeps; below 3 m/s the kinematic bicycle, blended up to 6. Its
  longitudinal tyre force follows the pedals with a first-order lag (``force_lag``, held in
  ``CarState.f_long``): TORCS covers about two thirds of a pedal change in the first step.
- Surface: ``car_step(..., off_road=True)`` (the env passes |trackPos| > 1 of the previous
  step) uses ``mu_offroad`` and ``rolling_offroad`` instead of ``mu`` and ``rolling``: the
  road's asphalt against the grass beside it, scaled as TORCS does (see below).
- Observation: ``omega = max(idle, rear wheel speed * ratio)`` (rad/s, SCR rpm = 10 omega);
  wheel speeds (rad/s, FR, FL, RR, RL as TORCS) from each contact point's speed over its
  radius, the rear ones with a drive slip ``drive_slip * F_d / (mu N_r)`` (plus any speed
  the traction limit refuses); locked (0) under a brake force above the grip.

Constants (``default_car``) are Debian's car1-trb1 (``cars/car1-trb1/car1-trb1.xml``, which
overrides ``categories/trb1.xml``), each cited there; ``torque_gain``,
``mu``, ``downforce``, ``rolling``, ``drive_slip`` and ``understeer`` are fitted to
real TORCS traces (``benchmarks/sim_vs_torcs.py``), ``slip_gain`` is set by hand, as their
comments say.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct

from sim_track import gearbox

G = 9.81
RPM = 2.0 * math.pi / 60.0  # rad/s per rpm (TORCS converts the XML's rpm to rad/s)


@struct.dataclass
class CarParams:
    """Car constants (SI units); every field is an array so params can be vmapped."""

    mass: jax.Array
    wheelbase: jax.Array
    half_track: jax.Array
    steer_lock: jax.Array
    steer_speed: jax.Array  # rad/s: the most the steered wheels turn per second
    wheel_radius: jax.Array  # rear (driven) wheels
    wheel_radius_front: jax.Array
    gear_ratios: jax.Array  # [6] overall ratios (gearbox x final drive), gears 1..6
    gear_eff: jax.Array  # [6] drivetrain efficiency per gear (gear x differential)
    torque_omega: jax.Array  # [K] rad/s, knots of the full-throttle torque curve
    torque: jax.Array  # [K] N m at those knots
    torque_gain: jax.Array
    engine_brake: jax.Array
    rev_limit: jax.Array
    revs_max: jax.Array
    idle: jax.Array
    shift_time: jax.Array
    brake_force: jax.Array
    mu: jax.Array
    mu_offroad: jax.Array
    downforce: jax.Array
    rear_downforce: jax.Array
    drag: jax.Array
    rolling: jax.Array
    rolling_offroad: jax.Array
    rear_weight: jax.Array
    cg_height: jax.Array
    slip_tau: jax.Array
    slip_gain: jax.Array
    drive_slip: jax.Array
    yaw_grip: jax.Array
    understeer: jax.Array
    gear_down_margin_kmh: jax.Array  # the gearbox's hysteresis (sim_track.gearbox); 0: none
    yaw_lag: jax.Array  # s per m/s: the yaw rate's lag behind the steering is yaw_lag * u
    cornering_stiffness: jax.Array  # 1/rad per unit front load: the front tyres' scrub
    yaw_inertia: jax.Array  # kg m^2 (the dynamic bicycle)
    tyre_ca: jax.Array  # the magic formula's slope at zero slip, per unit grip (dynamic)
    tyre_c: jax.Array  # its shape factor C (from the XML's "dynamic friction")
    tyre_e: jax.Array  # its curvature factor E
    brake_front: jax.Array  # the front axle's share of the brake force
    force_lag: jax.Array  # s: the longitudinal tyre force's time constant (dynamic car)
    # static: the tyre slip (yaw lag, scrub, brake lock) is computed only where it is on, so
    # the default car's step is the one it always was
    tyre_slip: bool = struct.field(pytree_node=False, default=False)
    # static: the dynamic bicycle (axle tyre forces, yaw inertia) replaces the kinematic yaw
    dynamic: bool = struct.field(pytree_node=False, default=False)


# ---- car1-trb1 (Debian torcs-data 1.3.7, /usr/share/games/torcs/) -----------------------
# cars/car1-trb1/car1-trb1.xml unless marked [trb1] (categories/trb1.xml, where the car file
# is silent). TORCS reads "rpm" values as rad/s (x 2 pi / 60).
CAR_XML = "cars/car1-trb1/car1-trb1.xml"
MASS_KG = 1150.0  # Car/mass
FUEL_L = 94.0  # Car/initial fuel (TORCS adds the fuel's mass, 1 kg per l; fuel factor 0 keeps it)
FRONT_WEIGHT = 0.52  # Car/front-rear weight repartition (front share)
CG_HEIGHT_M = 0.25  # Car/GC height
FRONT_AXLE_X, REAR_AXLE_X = 1.22, -1.42  # Front Axle/xpos, Rear Axle/xpos (m)
HALF_TRACK_M = (0.84 + 0.80) / 2  # |ypos| of the front (0.84) and rear (0.80) wheels
STEER_LOCK_DEG = 21.0  # Steer/steer lock
STEER_SPEED_DEG_S = 360.0  # Steer/max steer speed (simuv2 SimSteerUpdate limits the rate)
RIM_IN = 18.0  # */rim diameter (in)
FRONT_TYRE = (0.255, 0.40)  # Front * Wheel/tire width (m), tire height-width ratio
REAR_TYRE = (0.330, 0.30)  # Rear * Wheel/tire width, tire height-width ratio
GEARS = (3.0, 1.9, 1.4, 1.1, 0.9, 0.77)  # Gearbox/gears/1..6/ratio
GEAR_EFF = (0.955, 0.957, 0.950, 0.983, 0.948, 0.940)  # Gearbox/gears/1..6/efficiency
FINAL_DRIVE = 4.5  # Rear Differential/ratio
DIFF_EFF = 0.9625  # Rear Differential/efficiency
SHIFT_TIME_S = 0.15  # Gearbox/shift time
TORQUE_RPM = (0, 1000, 2000, 3000, 4000, 5000, 6000, 7000, 8000, 9000, 10000)  # Engine/data
TORQUE_NM = (100, 160, 190, 280, 350, 405, 443, 465, 483, 415, 360)  # points/*/rpm, Tq
REV_LIMIT_RPM = 9152.0  # Engine/revs limiter
REVS_MAX_RPM = 10000.0  # Engine/revs maxi
IDLE_RPM = 900.0  # Engine/tickover
TYRE_MU = 1.6  # */Wheel/mu
MAX_PRESSURE_PA = 29000e3  # Brake System/max pressure (kPa)
BRAKE_FRONT_SHARE = 0.54  # Brake System/front-rear brake repartition
BRAKE_FRONT = (0.380, 50e-4, 0.4)  # Front * Brake/disk diameter (m), piston area (m2), mu
BRAKE_REAR = (0.330, 25e-4, 0.4)  # Rear * Brake/disk diameter, piston area, mu
BODY_LENGTH_M, BODY_WIDTH_M = 4.52, 1.94  # Car/body length, body width
MASS_REPARTITION = 0.62  # Car/mass repartition coefficient (car.cpp's k of the inertia)
DYNAMIC_FRICTION = 0.8  # */Wheel/dynamic friction (80 %: the magic formula's R factor)
CX, FRONT_AREA = 0.35, 1.92  # Aerodynamics/Cx, front area (m2)
FRONT_CLIFT, REAR_CLIFT = 0.69, 0.7  # Aerodynamics/front Clift, rear Clift
FRONT_WING = (0.25, 6.0)  # Front Wing/area (m2), angle (deg)
REAR_WING = (0.7, 14.0)  # Rear Wing/area (m2), angle (deg)


def _radius(tyre: tuple[float, float]) -> float:
    """Wheel radius: rim radius + tyre height (width x aspect ratio), as TORCS's wheel.cpp."""
    return RIM_IN * 0.0254 / 2 + tyre[0] * tyre[1]


R_FRONT, R_REAR = _radius(FRONT_TYRE), _radius(REAR_TYRE)  # 0.3306 m, 0.3276 m
WHEELBASE_M = FRONT_AXLE_X - REAR_AXLE_X  # 2.64 m


def _brake_pair_forces_n() -> tuple[float, float]:
    """Full-pedal brake force at the contact patches of the front and of the rear pair: per
    wheel pressure x piston area x pad mu x disk radius / wheel radius (TORCS's brake.cpp)."""
    front = 2 * MAX_PRESSURE_PA * BRAKE_FRONT_SHARE * BRAKE_FRONT[1] * BRAKE_FRONT[2] \
        * BRAKE_FRONT[0] / 2 / R_FRONT
    rear = 2 * MAX_PRESSURE_PA * (1 - BRAKE_FRONT_SHARE) * BRAKE_REAR[1] * BRAKE_REAR[2] \
        * BRAKE_REAR[0] / 2 / R_REAR
    return front, rear


def _brake_force_n() -> float:
    """The full-pedal brake force of both pairs."""
    front, rear = _brake_pair_forces_n()
    return front + rear  # ~49 kN: far above the grip, so a full pedal locks the wheels


def _brake_front_share() -> float:
    """The front pair's share of the full-pedal brake force."""
    return _brake_pair_forces_n()[0] / _brake_force_n()


# Fitted to real TORCS (benchmarks/sim_vs_torcs.py measures the traces): least squares on
# the speed traces of car1-trb1 on e-track-2's start straight (asphalt, friction 1.2) at the
# TORCS steps' own dt: a launch at full throttle from the grid (10 s), full braking from 100
# and 200 km/h (the wheels lock) and coasting in gear from 200 km/h, with the constants above
# fixed. Results, and what the XML says:
# - MU 2.05: the locked-wheel deceleration at zero speed is 20.1 m/s^2 (TORCS: tyre mu 1.6 x
#   road friction 1.2 = 1.92 peak; its magic-formula curve and camber give a little more);
# - DOWNFORCE 2.33 N/(m/s)^2: the deceleration rises as 0.0041 u^2 at full brake (the XML's
#   body Clift 0.69 + 0.70 plus the wings' 4 rho A sin(angle), 0.13 + 0.83, give 2.35);
# - ROLLING 0.01 g: refitted with ENGINE_BRAKE and DRAG from the source (below) on the
#   launch, on constant part pedals from the grid (accel 0.4, 0.7, 1.0, with and without a
#   2 % brake, 20 s: the shift thresholds at which the car settles) and on coasting in
#   neutral from 100 and 200 km/h and in gear from 200 km/h; grid 0.0043-0.015 (TORCS: load
#   x the surface's 0.001; the straight's grade and the corner after it, which this flat
#   car lacks, are folded in). Until 2026-12-21 the fit had DRAG 0.38, ROLLING 0.0043 and
#   ENGINE_BRAKE 1.02, which matched coasting in gear but made part throttle 20-40 % weak:
#   at accel 0.7 with a 2 % brake the car hunted between 1st and 2nd at 50 km/h for good,
#   where TORCS reaches 80 (issue 16's greedy actors stalled on Alpine-1 that way);
# - TORQUE_GAIN 1.00: the XML's torque curve holds within 1 % at the engine speed TORCS
#   reports (turbo and clutch add nothing measurable under full throttle);
# - DRIVE_SLIP 0.065: TORCS's engine runs 4.6 % (2nd), 3.4 % (3rd), 2.2 % (4th) above the
#   rear wheels' rolling speed under full throttle, ~ proportional to F_d / (mu N_r);
# - SLIP_GAIN 0.0004 s^2/m: set by hand, not fitted yet; on the scripted laps it gives a
#   |speedY| 95th percentile of 3.2 / 1.7 km/h (Aalborg / Alpine-1) against TORCS's 2.7 / 1.3.
# - UNDERSTEER 0.006 rad per m/s^2 (about 3.4 deg/g): the bicycle's understeer gradient,
#   r = u tan(delta) / (wheelbase + understeer u^2), fitted on Aalborg's first three corners
#   (benchmarks/sim_vs_torcs.py, "cornering"): the scripted driver holding 40-75 km/h through
#   them in both backends; the grid 0-0.012 minimises the RMS trackPos difference along the
#   path where TORCS is on the road (0.138 at 0, 0.041 at 0.006; `python -m
#   benchmarks.sim_vs_torcs --understeer-grid 0,0.002,0.004,0.006,0.008,0.012`; with
#   --quick's 4 speeds 0.160 at 0, 0.055 at 0.006). Without it the JAX car
#   held the line at 55 km/h with |trackPos| 0.18 where TORCS runs out to 0.45.
MU, ROLLING = 2.05, 0.01
DOWNFORCE = 2.33
TORQUE_GAIN = 1.0
SLIP_GAIN, DRIVE_SLIP = 0.0004, 0.065
UNDERSTEER = 0.006
# - FORCE_LAG_S 0.007 (the dynamic car only): TORCS's longitudinal force does not follow a
#   pedal at once (its wheels' spin has to change first). In the first 0.02 s step after a
#   change it covers 72 % of the change (full brake after coasting at 95 km/h), 78 % (full
#   throttle after coasting), 66 % (half brake) and 64-70 % from full throttle to full brake
#   at 200 and 100 km/h (docs/notes/scripts/issue13_pedal_onset.py); a first-order lag's
#   share of a change in its first step is 1 - (tau / dt)(1 - exp(-dt / tau)), 67 % at
#   0.007 s. Set by hand between those onsets, not least squares.
FORCE_LAG_S = 0.007

# From the source, not fitted:
# - ENGINE_BRAKE 0.33: simuv2 engine.cpp reads the Engine section's "brake coefficient" with
#   default 0.33, and neither car1-trb1.xml nor categories/trb1.xml sets it; the torque
#   T_max * (a * (1 + k_b) - k_b) above is SimEngineUpdateTq's. Checked: in 1st gear the
#   JAX car's acceleration at accel 0.4 and 0.7 matches TORCS's within 1-3 %.
# - DRAG: simuv2 aero.cpp's body drag 0.5 rho Cx A plus each wing's rho A sin(angle) (rho
#   1.23 kg/m^3): 0.413 + 0.032 + 0.208 = 0.65 N/(m/s)^2.
AIR_DENSITY = 1.23
DRAG = 0.5 * AIR_DENSITY * CX * FRONT_AREA + sum(
    AIR_DENSITY * area * math.sin(math.radians(angle)) for area, angle in (FRONT_WING, REAR_WING))
ENGINE_BRAKE = 0.33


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
MU_OFFROAD = MU * GRASS_FRICTION / ROAD_FRICTION
ROLLING_OFFROAD = ROLLING + (GRASS_ROLLRES - ROAD_ROLLRES)

# Tyre slip (optional, off in default_car; ``with_tyre_slip`` switches it on). TORCS's car
# cannot turn its yaw rate round at once (yaw inertia), so a weaving steer puts the front
# tyres at slip angles that cost speed; the default car's kinematic yaw costs none, and its
# brake takes at most the grip, so throttle still subtracts from a locking brake.
# Measured (benchmarks/sim_vs_torcs.py, "weaving"): accel 0.9 from the grid with a steer
# square wave (+/-0.3 to +/-1, half periods of 3-10 steps) leaves TORCS 16-42 km/h slower at
# 11.5 s than without it, the default car 3-14 km/h; trained agents, whose steering is
# bang-bang, switch sign every ~5 steps in TORCS and every step on the default car. Fitted
# jointly (grids below, throwaway scripts of 2026-12-24 described in docs/notes/issue-13.md):
# the weaving speed traces (mean error 2.2 % at 0.5 s samples) and 15 saved agents' greedy
# closed-loop distances over 2,000 steps on both tracks (mean |log(JAX / TORCS)| 0.30 against
# the default car's 0.42; TORCS >= 80 % of the JAX car for 27 of 30 runs against 23).
# - YAW_LAG 0.004 s per m/s: the yaw rate's lag, proportional to speed as a dynamic
#   bicycle's yaw response (grid 0-0.006);
# - CORNERING_STIFFNESS 10 per rad (per unit front load): the scrub's linear slope (grid
#   5-38; simuv2's own magic-formula slope, stiffness 20 x mu 1.6 x friction 1.2 = 38, fits
#   the weaving traces with a lag of 0.002 but not the agents' closed loops);
# - brake lock: a pedal above the grip locks the wheels whatever the throttle (TORCS at
#   accel 0.95 and brake 0.8 from 90 km/h: 17 km/h after 1 s; default car 30, with it 14).
WHEEL_STIFFNESS = 20.0  # */Wheel/stiffness
YAW_LAG = 0.004
CORNERING_STIFFNESS = 10.0

# Dynamic bicycle (optional, off in default_car; ``with_dynamics`` switches it on): the
# lateral and yaw motion from the front and rear axles' tyre forces, as simuv2 computes each
# wheel's (wheel.cpp SimWheelUpdateForce, car.cpp SimCarUpdateForces), lumped per axle:
# - YAW_INERTIA: car.cpp's Iz = mass (width^2 + k^2 length^2) / 12 with Car/body width 1.94,
#   body length 4.52, mass repartition coefficient k 0.62 and the car's mass without fuel:
#   1,113 kg m^2;
# - the magic formula F / (mu N) = sin(C atan(B s (1 - E) + E atan(B s))), B = Ca / C, of the
#   slip s: Ca the */Wheel/stiffness 20, C = 2 - asin(R) 2 / pi with R the "dynamic
#   friction" 0.8 (C 1.41), E simuv2's default 0.7 (the XML sets none); its peak is at
#   s = 0.26 and a sliding tyre (s ~ 1) keeps 93 % of it;
# - combined slip: an axle's longitudinal force share x (drive or brake over its grip)
#   leaves sqrt(1 - x^2) of its lateral force (a friction ellipse); at x >= 1 the wheels spin
#   or lock and slide, and the axle's lateral force is what TORCS's slip vector gives then,
#   F(s) sin(alpha) / s with s = sqrt(1 + sin^2 alpha) (so a spinning rear lets go and the car
#   spins, as TORCS's does on corner exits under full throttle).
YAW_INERTIA = MASS_KG * (BODY_WIDTH_M ** 2 + MASS_REPARTITION ** 2 * BODY_LENGTH_M ** 2) / 12.0
MF_C = 2.0 - math.asin(DYNAMIC_FRICTION) * 2.0 / math.pi
MF_E = 0.7
DYN_SUBSTEPS = 5  # the axle forces are stiff at low speed: 4 ms substeps keep Euler stable
DYN_BLEND_MS = (3.0, 6.0)  # kinematic below 3 m/s, dynamic above 6, blended between


def default_car(**overrides: float) -> CarParams:
    """car1-trb1's constants (see the module's tables); keyword overrides replace fields."""
    f = lambda v: jnp.asarray(v, dtype=jnp.float32)  # noqa: E731
    base = dict(
        mass=MASS_KG + FUEL_L, wheelbase=WHEELBASE_M, half_track=HALF_TRACK_M,
        steer_lock=math.radians(STEER_LOCK_DEG), steer_speed=math.radians(STEER_SPEED_DEG_S),
        wheel_radius=R_REAR,
        wheel_radius_front=R_FRONT,
        gear_ratios=[g * FINAL_DRIVE for g in GEARS],
        gear_eff=[e * DIFF_EFF for e in GEAR_EFF],
        torque_omega=[r * RPM for r in TORQUE_RPM], torque=list(TORQUE_NM),
        torque_gain=TORQUE_GAIN, engine_brake=ENGINE_BRAKE,
        rev_limit=REV_LIMIT_RPM * RPM, revs_max=REVS_MAX_RPM * RPM, idle=IDLE_RPM * RPM,
        shift_time=SHIFT_TIME_S, brake_force=_brake_force_n(),
        mu=MU, mu_offroad=MU_OFFROAD, downforce=DOWNFORCE,
        rear_downforce=DOWNFORCE * REAR_CLIFT / (FRONT_CLIFT + REAR_CLIFT),
        drag=DRAG, rolling=ROLLING, rolling_offroad=ROLLING_OFFROAD,
        rear_weight=1.0 - FRONT_WEIGHT, cg_height=CG_HEIGHT_M,
        slip_tau=0.05, slip_gain=SLIP_GAIN, drive_slip=DRIVE_SLIP, yaw_grip=1.15,
        understeer=UNDERSTEER, gear_down_margin_kmh=gearbox.GEAR_DOWN_MARGIN_KMH,
        yaw_lag=YAW_LAG, cornering_stiffness=CORNERING_STIFFNESS,
        yaw_inertia=YAW_INERTIA, tyre_ca=WHEEL_STIFFNESS, tyre_c=MF_C, tyre_e=MF_E,
        brake_front=_brake_front_share(), force_lag=FORCE_LAG_S,
    )
    unknown = set(overrides) - set(base)
    if unknown:
        raise ValueError(f"unknown car constant(s) {sorted(unknown)}; allowed: {sorted(base)}")
    base.update(overrides)
    return CarParams(**{k: f(v) for k, v in base.items()})


def with_dynamics(car: CarParams, on: bool = True) -> CarParams:
    """``car`` with the dynamic bicycle (``on``: axle tyre forces from TORCS's magic
    formula, yaw inertia, combined slip) or with the kinematic yaw (the default car's)."""
    if on and car.tyre_slip:
        raise ValueError("the dynamic bicycle replaces the tyre slip's yaw lag and scrub: "
                         "choose tyre_slip or dynamic, not both")
    return car.replace(dynamic=bool(on))


def with_tyre_slip(car: CarParams, on: bool = True) -> CarParams:
    """``car`` with the tyre slip effects (``on``: the yaw lag ``yaw_lag``, the front tyres'
    scrub ``cornering_stiffness`` and the brake lock) or without them (the default car's)."""
    return car.replace(tyre_slip=bool(on))


# Per-episode randomisation (``SimTrackEnv.default_params(car_spread=)``): the constants a
# float spread draws, each scaled by its own factor U(1 - spread, 1 + spread) at every reset.
# The ones the fits above were least sure of or that TORCS's car varies with (grip, torque,
# drag, the lateral response); "mu" scales the off-road grip with the road's.
SPREAD_FIELDS = ("mu", "torque_gain", "drag", "understeer", "yaw_lag", "cornering_stiffness",
                 "slip_gain")
# the dynamic bicycle's: its own lateral constants instead of the kinematic model's
DYNAMIC_SPREAD_FIELDS = ("mu", "torque_gain", "drag", "yaw_inertia", "tyre_ca")
_SCALED_WITH = {"mu": ("mu", "mu_offroad")}
MAX_SPREAD = 0.9


def car_spread(spread: float | dict[str, float] | None,
               fields: tuple[str, ...] = SPREAD_FIELDS) -> tuple[tuple[str, float], ...]:
    """Checked (field, relative spread) pairs: a float applies to every one of ``fields``
    (``SPREAD_FIELDS``, or ``DYNAMIC_SPREAD_FIELDS`` for the dynamic car), a mapping names
    its own scalar ``CarParams`` fields; None or 0: none."""
    if spread is None:
        return ()
    if isinstance(spread, (int, float)) and not isinstance(spread, bool):
        items = {f: spread for f in fields}
    elif isinstance(spread, dict):
        items = spread
    else:
        raise ValueError("car_spread: a relative spread (float) or a {car constant: spread} "
                         f"mapping, got {spread!r}")
    scalars = sorted(f.name for f in dataclasses.fields(CarParams)
                     if f.metadata.get("pytree_node", True)  # not the static switches
                     and f.name not in ("gear_ratios", "gear_eff", "torque_omega", "torque"))
    out = []
    for name, v in items.items():
        if name not in scalars:
            raise ValueError(f"car_spread: {name!r} is not a scalar car constant; allowed: "
                             f"{scalars}")
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= MAX_SPREAD:
            raise ValueError(f"car_spread[{name!r}]: a relative spread from 0 to {MAX_SPREAD} "
                             f"(0.2: factors 0.8-1.2 per episode), got {v!r}")
        if v > 0.0:
            out.append((name, float(v)))
    return tuple(sorted(out))


def scale_car(car: CarParams, names: tuple[str, ...], factors: jax.Array) -> CarParams:
    """``car`` with field ``names[i]`` multiplied by ``factors[i]`` (an episode's car)."""
    new = {}
    for i, name in enumerate(names):
        for field in _SCALED_WITH.get(name, (name,)):
            new[field] = getattr(car, field) * factors[i]
    return car.replace(**new)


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
    shift: jax.Array  # s left in the current gear shift (no drive meanwhile)
    wheel_angle: jax.Array  # rad, the steered wheels (+ left), rate-limited
    omega: jax.Array
    wheel_spin: jax.Array  # [4] rad/s: FR, FL, RR, RL
    # N: the longitudinal tyre force at the end of the step (the dynamic car's force lag);
    # None for the other cars, so their state and checkpoints are what they always were
    f_long: jax.Array | None = None


def car_at_rest(x: jax.Array, y: jax.Array, yaw: jax.Array, car: CarParams) -> CarState:
    """A car standing still at a pose, engaging first gear (a shift, as TORCS's first step
    out of neutral), engine idling."""
    z = jnp.zeros((), jnp.float32)
    return CarState(x=jnp.asarray(x, jnp.float32), y=jnp.asarray(y, jnp.float32),
                    yaw=jnp.asarray(yaw, jnp.float32), u=z, v=z, yaw_rate=z,
                    gear=jnp.ones((), jnp.int32), shift=car.shift_time + z, wheel_angle=z,
                    omega=car.idle + z,
                    wheel_spin=jnp.zeros((4,), jnp.float32), f_long=z if car.dynamic else None)


def car_at_speed(x: jax.Array, y: jax.Array, yaw: jax.Array, u: jax.Array, car: CarParams
                 ) -> CarState:
    """A car rolling straight ahead at u (m/s) along its yaw, in the gearbox rule's gear
    for u with no shift under way, wheels rolling, engine at the wheels' speed (no slip);
    at u = 0 exactly :func:`car_at_rest`. The JAX car's "flying" starts."""
    rest = car_at_rest(x, y, yaw, car)
    u = jnp.maximum(jnp.asarray(u, jnp.float32), 0.0)
    gear = gearbox.gear_for(u * 3.6, xp=jnp)
    omega = jnp.clip(u / car.wheel_radius * car.gear_ratios[gear - 1], car.idle, car.revs_max)
    spin = jnp.stack([u / car.wheel_radius_front] * 2 + [u / car.wheel_radius] * 2)
    moving = rest.replace(u=u, gear=gear, shift=jnp.zeros_like(u), omega=omega,
                          wheel_spin=spin.astype(jnp.float32))
    return jax.tree.map(lambda a, b: jnp.where(u > 0.0, a, b), moving, rest)


def _gear(gear: jax.Array, u: jax.Array, car: CarParams) -> jax.Array:
    """The shared gearbox rule (``sim_track.gearbox``) at speed u (m/s) from ``gear``;
    gears 1..6."""
    return gearbox.gear_for(u * 3.6, xp=jnp, current=gear,
                            down_margin_kmh=car.gear_down_margin_kmh)


def _shift(st: CarState, u: jax.Array, car: CarParams, dt: jax.Array
           ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(gear, shift time left after the step, share of the step the engine drives).

    TORCS (simuv2 ``SimGearboxUpdate``): a gear request is taken only once the clutch of
    the last shift is released, and a shift cuts the drive for ``shift_time``. The request
    is the shared rule's gear for the speed at the step start; a shift ending inside the
    step lets the engine drive for the rest of it, or starts the next shift right there.
    """
    rem = st.shift  # s left of the current shift at the step start
    want = _gear(st.gear, u, car)
    starts = (rem < dt) & (want != st.gear)
    gear = jnp.where(starts, want, st.gear)
    shift = jnp.where(starts, car.shift_time - (dt - rem), jnp.maximum(rem - dt, 0.0))
    drive = jnp.where(starts, 0.0, jnp.clip((dt - rem) / dt, 0.0, 1.0))
    return gear, jnp.maximum(shift, 0.0), drive


def full_torque(omega: jax.Array, car: CarParams) -> jax.Array:
    """Full-throttle engine torque (N m) at engine speed omega (rad/s): the XML's curve."""
    return car.torque_gain * jnp.interp(omega, car.torque_omega, car.torque)


def magic_formula(s: jax.Array, car: CarParams) -> jax.Array:
    """TORCS's tyre force per unit grip at slip s (simuv2 wheel.cpp; s capped at 1.5)."""
    bx = car.tyre_ca / car.tyre_c * jnp.minimum(s, 1.5)
    return jnp.sin(car.tyre_c * jnp.arctan(bx * (1.0 - car.tyre_e)
                                           + car.tyre_e * jnp.arctan(bx)))


def sliding_formula(car: CarParams) -> tuple[jax.Array, jax.Array]:
    """(MF(1), MF(sqrt 2) - MF(1)): a sliding tyre's slip s = sqrt(1 + sin^2 alpha) lies in
    [1, sqrt 2], where MF(s) is within 0.25 % (absolute, of the peak 1) of the line
    MF(1) + sin^2(alpha) (MF(sqrt 2) - MF(1)); computed once per step, not per substep."""
    mf1 = magic_formula(jnp.float32(1.0), car)
    return mf1, magic_formula(jnp.float32(math.sqrt(2.0)), car) - mf1


def _axle_lateral(grip: jax.Array, sin_alpha: jax.Array, x: jax.Array, car: CarParams,
                  slide: tuple[jax.Array, jax.Array]) -> jax.Array:
    """An axle's lateral force (N, towards + alpha) at slip angle alpha (given as its sine)
    with grip mu N, whose tyres also carry the longitudinal share x of that grip (module
    docstring; ``slide``: ``sliding_formula(car)``)."""
    sy2 = sin_alpha * sin_alpha
    sy = jnp.abs(sin_alpha)
    rolling = magic_formula(sy, car) * jnp.sqrt(jnp.maximum(1.0 - x * x, 0.0))
    sliding = (slide[0] + sy2 * slide[1]) * sy / jnp.sqrt(1.0 + sy2)
    share = jnp.where(x >= 1.0, sliding, jnp.maximum(rolling, sliding))
    return grip * share * jnp.sign(sin_alpha)


def _dynamic_yaw(st: CarState, u: jax.Array, delta: jax.Array, n_front: jax.Array,
                 n_rear: jax.Array, x_front: jax.Array, x_rear: jax.Array, mu: jax.Array,
                 car: CarParams, dt: jax.Array
                 ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """The dynamic bicycle over one step (``DYN_SUBSTEPS`` Euler substeps): (yaw change,
    v, yaw rate, forward speed change from the lateral forces), blended with the kinematic
    bicycle at low speed."""
    m = car.mass
    a = car.rear_weight * car.wheelbase  # CG to the front axle
    b = (1.0 - car.rear_weight) * car.wheelbase
    grip_f, grip_r = mu * jnp.maximum(n_front, 0.0), mu * jnp.maximum(n_rear, 0.0)
    cos_d, sin_d = jnp.cos(delta), jnp.sin(delta)
    h = dt / DYN_SUBSTEPS
    slide = sliding_formula(car)

    def substep(_, carry):
        v, r, uk, dyaw = carry
        us = jnp.maximum(uk, 1.0)
        # the slip angles' sines, sin(delta - atan2(p, u)) and sin(-atan2(q, u)), as ratios
        pf, pr = v + a * r, v - b * r
        sin_f = (sin_d * us - cos_d * pf) / jnp.sqrt(us * us + pf * pf)
        fyf = _axle_lateral(grip_f, sin_f, x_front, car, slide)
        fyr = _axle_lateral(grip_r, -pr / jnp.sqrt(us * us + pr * pr), x_rear, car, slide)
        dv = (fyf * cos_d + fyr) / m - uk * r
        dr = (a * fyf * cos_d - b * fyr) / car.yaw_inertia
        du = v * r - fyf * sin_d / m
        v, r, uk = v + h * dv, r + h * dr, uk + h * du
        return v, r, uk, dyaw + h * r

    # a loop, not unrolled: XLA CPU would recompute the shared sines and cosines inside
    # every fusion that reads them (about 1.7x the env's cost of this car)
    v, r, uk, dyaw = jax.lax.fori_loop(0, DYN_SUBSTEPS, substep,
                                       (st.v, st.yaw_rate, u, jnp.zeros_like(u)))
    w = jnp.clip((u - DYN_BLEND_MS[0]) / (DYN_BLEND_MS[1] - DYN_BLEND_MS[0]), 0.0, 1.0)
    r_kin = u * jnp.tan(delta) / car.wheelbase
    return (w * dyaw + (1.0 - w) * dt * r_kin, w * v + (1.0 - w) * b * r_kin,
            w * r + (1.0 - w) * r_kin, w * (uk - u))


def car_step(st: CarState, action: jax.Array, car: CarParams, dt: jax.Array,
             off_road: jax.Array | bool = False) -> CarState:
    """Advance the car by ``dt`` under a clipped action (steer, accel, brake); ``off_road``
    (bool) selects the off-road grip and rolling resistance."""
    steer, accel, brake = action[0], action[1], action[2]
    mu = jnp.where(off_road, car.mu_offroad, car.mu)
    rolling = jnp.where(off_road, car.rolling_offroad, car.rolling)
    m = car.mass
    u, v = st.u, st.v
    u2 = u * u

    gear, shift, drive = _shift(st, u, car, dt)
    ratio = car.gear_ratios[gear - 1]
    eta = car.gear_eff[gear - 1]
    w_wheel = u / car.wheel_radius * ratio
    n_rear = car.rear_weight * m * G + car.rear_downforce * u2
    # the drive slip of the rear tyres runs the engine faster than the wheels' rolling speed
    # (TORCS: 2-5 % under full throttle); one fixed-point pass finds the slip at its torque
    slip_k = car.drive_slip * accel * ratio * eta / (car.wheel_radius * mu * n_rear)
    slip = slip_k * full_torque(jnp.maximum(car.idle, w_wheel), car)
    w_e = jnp.maximum(car.idle, w_wheel * (1.0 + slip))
    t_max = full_torque(w_e, car)
    k_b = car.engine_brake * (w_e - car.idle) / (car.revs_max - car.idle)
    throttle = jnp.where(w_e < car.rev_limit, accel, 0.0)
    torque = t_max * (throttle * (1.0 + k_b) - k_b)
    f_engine = drive * torque * ratio * eta / car.wheel_radius

    # grip: load-dependent limits (downforce, and the drive's own load transfer on the rear)
    f_grip = mu * (m * G + car.downforce * u2)
    f_trac = mu * n_rear / (1.0 - mu * car.cg_height / car.wheelbase)
    f_drive = jnp.clip(f_engine, -f_trac, f_trac)
    f_brake_req = brake * car.brake_force
    # default car: the brakes take at most the grip, so throttle still subtracts from a
    # locking brake; tyre slip: the brake works against the drive as well (TORCS: the
    # driven wheels lock under a pedal well above the grip, whatever the throttle)
    f_brake = f_brake_req if car.tyre_slip else jnp.minimum(f_brake_req, f_grip)
    f_resist = car.drag * u2 + rolling * m * G * (u > 0.0)
    f_long = jnp.clip(f_drive - f_brake, -f_grip, f_grip)
    f_end = None
    if car.dynamic:  # the tyre force follows the pedals with the lag force_lag: f_long is
        # its mean over the step, f_end its value at the step's end
        if st.f_long is None:
            raise ValueError("car_step: the dynamic car's state carries its tyre force "
                             "(CarState.f_long); make the state with car_at_rest or "
                             "car_at_speed of the dynamic car, not of another car")
        lag = jnp.maximum(car.force_lag, 1e-6)
        decay = jnp.exp(-dt / lag)
        f_end = f_long + (st.f_long - f_long) * decay
        f_long = f_long + (st.f_long - f_long) * (lag / dt * (1.0 - decay))
    a_grip = f_grip / m
    a_long_tyre = f_long / m
    a_lat_max = jnp.sqrt(jnp.maximum(a_grip * a_grip - a_long_tyre * a_long_tyre, 0.0))

    # TORCS turns the wheels towards steer * lock at most steer_speed rad/s
    step = car.steer_speed * dt
    delta = st.wheel_angle + jnp.clip(steer * car.steer_lock - st.wheel_angle, -step, step)
    r_max = car.yaw_grip * a_lat_max / jnp.maximum(u, 1.0)
    r = jnp.clip(u * jnp.tan(delta) / (car.wheelbase + car.understeer * u2), -r_max, r_max)
    n_front = (1.0 - car.rear_weight) * m * G + (car.downforce - car.rear_downforce) * u2
    f_scrub = 0.0
    if car.tyre_slip:  # the yaw lag (time constant yaw_lag * u) and the front tyres' scrub
        r = st.yaw_rate + (r - st.yaw_rate) * jnp.minimum(
            1.0, dt / jnp.maximum(car.yaw_lag * u, dt))
        alpha = jnp.abs(delta - jnp.arctan(r * (car.wheelbase + car.understeer * u2)
                                           / jnp.maximum(u, 1.0)))
        f_scrub = jnp.minimum(car.cornering_stiffness * n_front * alpha, mu * n_front) \
            * jnp.sin(alpha) * (u > 1.0)
    if car.dynamic:  # the axles' tyre forces turn the car (module docstring)
        transfer = car.cg_height / car.wheelbase * f_long
        n_front = n_front - transfer
        n_rear_d = n_rear + transfer
        brake_f = f_brake_req * car.brake_front
        x_front = brake_f / jnp.maximum(mu * n_front, 1.0)
        x_rear = jnp.abs(f_engine - (f_brake_req - brake_f)) / jnp.maximum(mu * n_rear_d, 1.0)
        dyaw, v_new, r, du_lat = _dynamic_yaw(st, u, delta, n_front, n_rear_d, x_front,
                                              x_rear, mu, car, dt)
        u_new = jnp.maximum(u + dt * (f_long - f_resist) / m + du_lat, 0.0)
        yaw = st.yaw + dyaw
    else:
        l_r = (1.0 - car.rear_weight) * car.wheelbase
        v_star = r * (l_r - car.slip_gain * u2)
        tau = jnp.maximum(car.slip_tau, dt)
        a_lat = jnp.clip(u * r + (v_star - v) / tau, -a_lat_max, a_lat_max)
        du = (f_long - f_resist - f_scrub) / m + (v - v_star) * r  # steady sideslip: no cost
        dv = a_lat - u * r
        u_new = jnp.maximum(u + dt * du, 0.0)
        v_new = v + dt * dv
        yaw = st.yaw + dt * r
    v_new = jnp.where(u_new < 0.1, 0.0, v_new)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    x = st.x + dt * (u_new * c - v_new * s)
    y = st.y + dt * (u_new * s + v_new * c)

    slip = car.drive_slip * jnp.maximum(f_drive, 0.0) / (mu * n_rear)  # slip ratio
    spin = jnp.maximum(f_engine - f_drive, 0.0) / m  # m/s the traction limit refuses
    locked = f_brake_req > f_grip
    side = r * car.half_track
    front = jnp.stack([u_new + side, u_new - side]) / car.wheel_radius_front
    rear = (jnp.stack([u_new + side, u_new - side]) * (1.0 + slip) + spin) / car.wheel_radius
    wheel_spin = jnp.where(locked, 0.0, jnp.maximum(jnp.concatenate([front, rear]), 0.0))
    omega = jnp.maximum(car.idle, (u_new * (1.0 + slip) + spin) / car.wheel_radius * ratio)
    omega = jnp.minimum(jnp.where(locked, car.idle, omega), car.revs_max)
    return CarState(x=x, y=y, yaw=yaw, u=u_new, v=v_new, yaw_rate=r, gear=gear, shift=shift,
                    wheel_angle=delta, omega=omega, wheel_spin=wheel_spin, f_long=f_end)
