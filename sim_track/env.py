"""The functional single-car env (gymnax 1.0 shape) on a real TORCS track.

    env = SimTrackEnv()
    params = env.default_params(track="aalborg", max_steps=10_000)
    obs, state = env.reset(key, params)
    obs, state, reward, terminated, truncated, info = env.step(key, state, action, params)

Everything is a pure function of arrays: jit it, vmap it over keys, params or tracks
(``stack_params``). ``step`` auto-resets: when ``terminated | truncated`` the returned obs and
state are a fresh start's; ``info["terminal_obs"]`` is the observation before any reset.

Episode rules are ``sim_track.rules``' (``default_params(rules="paper" | "reference" |
an EpisodeRules)``, held as arrays in EnvParams so they may differ per vmapped env).
Terminated: facing backwards (cos(angle) < 0), no progress (speedX * cos(angle) below
``min_progress_kmh`` for ``no_progress_steps`` consecutive steps; 0 disables it), and off
the road (|trackPos| > 1) where ``offroad_ends`` ("paper"). Where it does not
("reference"), the car drives on off the road, on the off-road surface (lower grip, higher
rolling resistance: ``sim_track.car``), its rays reading -1, until it is back on the road
or past ``barrier_track_pos`` (without ``walls`` this car has no barriers: that ends the
episode, ``info["barrier"]``; with ``walls`` TORCS's walls hold it at the track's barriers,
``sim_track.walls``: it slides along them, or sticks, as TORCS's car does). Truncated:
``max_steps`` steps reached (and not terminated).

Starts: at rest, centred, on the start line, or with ``random_start`` on one of
``n_starts`` evenly spaced points of the centreline, drawn uniformly at each reset; the
start observations are precomputed in ``EnvParams`` so a reset costs no ray casting.
``start_speed_kmh`` > 0 makes them "flying" starts (JAX car only; TORCS starts on the
grid): start k rolls along the centreline at ``frac(k * 0.618...) * start_speed_kmh``
(a golden-ratio sequence, so neighbouring points get far-apart speeds), in the gearbox's
gear for that speed (``sim_track.car.car_at_speed``).

Car randomisation (``car_spread``, off by default): each reset draws the episode's factors
of some car constants, U(1 - spread, 1 + spread) each (``sim_track.car.car_spread``), held in
``EnvState.car_scale``, so one policy trains on a family of cars around the calibrated one
(to survive the JAX car's mismatch with TORCS's). ``reset_at`` starts the nominal car.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sim_track import obs as obs_lib
from sim_track import rules as rules_lib
from sim_track import walls as walls_lib
from sim_track.car import (
    DYNAMIC_SPREAD_FIELDS,
    SPREAD_FIELDS,
    CarParams,
    CarState,
    car_at_speed,
    car_step,
    default_car,
    scale_car,
    with_dynamics,
    with_tyre_slip,
)
from sim_track.car import car_spread as spread_pairs
from sim_track.sensors import centreline_pose, localise, rangefinders, wrap_angle
from sim_track.tracks import Track, load_track, pad_track

MS_TO_KMH = 3.6
# default_params keywords of the JAX car alone (TORCS has its own tyres and yaw dynamics)
JAX_CAR_OPTIONS = ("tyre_slip", "dynamic", "car_spread", "walls")
GOLDEN = (np.sqrt(5.0) - 1.0) / 2.0  # the flying starts' speed sequence
FLYING_N_STARTS = 1024  # start points of flying starts (Aalborg: one per 2.5 m)


def flying_starts(start_speed_kmh: float) -> dict[str, Any]:
    """``default_params`` keywords for flying training starts at 0..start_speed_kmh km/h."""
    return {"random_start": True, "start_speed_kmh": start_speed_kmh,
            "n_starts": FLYING_N_STARTS}


@struct.dataclass
class EnvParams:
    """Everything that may differ between envs: track, car, sensors, rules, start table."""

    track: Track
    car: CarParams
    rangefinder_angles: jax.Array  # [R] rad, car-relative, + left
    dt: jax.Array
    max_steps: jax.Array
    min_progress_kmh: jax.Array
    no_progress_steps: jax.Array
    offroad_ends: jax.Array  # bool
    barrier_track_pos: jax.Array  # |trackPos| that ends an episode (no barriers here)
    start_seg: jax.Array  # [K]
    start_s: jax.Array  # [K]
    start_pose: jax.Array  # [K, 3] x, y, yaw
    start_u: jax.Array  # [K] m/s (0: at rest)
    start_obs: jax.Array  # [K, 29]
    # static: (car field, relative spread) pairs drawn per episode (sim_track.car.car_spread)
    car_spread: tuple = struct.field(pytree_node=False, default=())
    # static: TORCS's walls hold the car (sim_track.walls) instead of the barrier stand-in
    walls: bool = struct.field(pytree_node=False, default=False)


@struct.dataclass
class EnvState:
    """Car state plus where it is on the track and the episode's counters."""

    car: CarState
    seg: jax.Array
    s: jax.Array
    t: jax.Array
    no_progress: jax.Array
    distance: jax.Array  # metres raced along the centreline this episode
    off_road: jax.Array  # bool: |trackPos| > 1 after the last step (the surface of the next)
    car_scale: jax.Array  # [len(params.car_spread)] this episode's factors of those constants


@struct.dataclass
class Sensors:
    """The SCR readings (SCR units) of one car."""

    angle: jax.Array
    track: jax.Array
    track_pos: jax.Array
    speed_x: jax.Array
    speed_y: jax.Array
    speed_z: jax.Array
    wheel_spin: jax.Array
    rpm: jax.Array
    seg: jax.Array
    s: jax.Array


def read_sensors(track: Track, car: CarState, seg_guess: jax.Array,
                 angles: jax.Array) -> Sensors:
    """Localise the car and read the SCR sensors (rays all -1 off the road)."""
    seg, _, d, s, heading = localise(track, seg_guess, car.x, car.y)
    return sensors_at(track, car, seg, d, s, heading, angles)


def sensors_at(track: Track, car: CarState, seg: jax.Array, d: jax.Array, s: jax.Array,
               heading: jax.Array, angles: jax.Array) -> Sensors:
    """The SCR sensors of a car localised at sub-segment ``seg``, lateral offset ``d`` (m,
    + left), arc length ``s``, the track heading there ``heading``."""
    half = jnp.where(d >= 0.0, track.half_width_left[seg], track.half_width_right[seg])
    track_pos = d / half
    rays = rangefinders(track, seg, car.x, car.y, car.yaw, angles,
                        obs_lib.RANGEFINDER_RANGE_M)
    rays = jnp.where(jnp.abs(track_pos) <= 1.0, rays, -1.0)
    return Sensors(angle=wrap_angle(heading - car.yaw), track=rays, track_pos=track_pos,
                   speed_x=car.u * MS_TO_KMH, speed_y=car.v * MS_TO_KMH,
                   speed_z=jnp.zeros_like(car.u), wheel_spin=car.wheel_spin,
                   rpm=10.0 * car.omega, seg=seg, s=s)


def sensors_obs(sn: Sensors) -> jax.Array:
    """The 29-value observation of ``sim_track.obs`` from SCR readings."""
    return obs_lib.build_obs(sn.angle, sn.track, sn.track_pos, sn.speed_x, sn.speed_y,
                             sn.speed_z, sn.wheel_spin, sn.rpm, xp=jnp)


def _computed_once(x: jax.Array) -> jax.Array:
    """``x`` itself, materialised: XLA CPU would redo the long chain of cheap ops behind it
    inside every fusion that reads it (and drops optimization_barrier), but never fuses a sort."""
    return jax.lax.sort(jnp.stack([x, x]), dimension=0)[0]


def _start_state(params: EnvParams, k: jax.Array) -> EnvState:
    pose = params.start_pose[k]
    z = jnp.zeros((), jnp.int32)
    return EnvState(car=car_at_speed(pose[0], pose[1], pose[2], params.start_u[k],
                                     params.car),
                    seg=params.start_seg[k], s=params.start_s[k], t=z, no_progress=z,
                    distance=jnp.zeros((), jnp.float32), off_road=jnp.zeros((), bool),
                    car_scale=jnp.ones((len(params.car_spread),), jnp.float32))


@dataclasses.dataclass(frozen=True)
class SimTrackEnv:
    """Stateless, hashable env object (static under jit); all data lives in EnvParams."""

    obs_dim: int = obs_lib.OBS_DIM
    action_dim: int = obs_lib.ACTION_DIM

    def default_params(
        self,
        track: str | Track = "aalborg",
        max_steps: int | None = None,
        random_start: bool = False,
        n_starts: int = 64,
        start_speed_kmh: float = 0.0,
        rangefinder_angles_deg: Any = obs_lib.DEFAULT_RANGEFINDER_ANGLES_DEG,
        min_progress_kmh: float | None = None,
        no_progress_steps: int | None = None,
        dt: float = 0.02,
        car: CarParams | None = None,
        rules: str | rules_lib.EpisodeRules = "paper",
        offroad_ends: bool | None = None,
        barrier_track_pos: float | None = None,
        gear_down_margin_kmh: float | None = None,
        tyre_slip: bool | None = None,
        dynamic: bool | None = None,
        car_spread: float | dict[str, float] | None = None,
        walls: bool | None = None,
    ) -> EnvParams:
        """Build EnvParams (host side, once): track by name/path or a :class:`Track`.

        ``rules``: a rule-set name of ``sim_track.rules.RULE_SETS`` ("paper", the default,
        or "reference") or an EpisodeRules; ``max_steps`` and the rule keywords given (not
        None) replace its fields (the sets' max_steps is 10,000). ``gear_down_margin_kmh``
        (not None) replaces the car's gearbox hysteresis (``sim_track.gearbox``);
        ``tyre_slip`` (not None) switches the car's tyre slip effects on or off (yaw lag,
        front-tyre scrub, brake lock: ``sim_track.car.with_tyre_slip``; a JAX-car option,
        TORCS has its own tyres); ``dynamic`` (not None) switches the dynamic bicycle on or
        off (axle tyre forces, yaw inertia: ``sim_track.car.with_dynamics``); ``car_spread``
        (a relative spread, or {field: spread}) randomises car constants per episode (module
        docstring; a JAX-car option); ``walls`` (not None) puts TORCS's walls at the track's
        barriers (``sim_track.walls``: a car slides along them, and ``barrier_track_pos``
        ends no episode; a JAX-car option, TORCS has its own).
        """
        trk = load_track(track) if isinstance(track, str) else track
        angles = np.asarray(rangefinder_angles_deg, dtype=np.float64)
        if angles.ndim != 1 or np.any(np.abs(angles) > 90.0):
            raise ValueError("rangefinder_angles_deg: a 1-D sequence of angles in [-90, 90] "
                             f"degrees, got {angles!r}")
        if n_starts < 1:
            raise ValueError(f"n_starts must be >= 1, got {n_starts}")
        if not 0.0 <= start_speed_kmh <= 300.0:
            raise ValueError("start_speed_kmh: the flying starts' top speed in km/h, from 0 "
                             f"(starts at rest) to 300, got {start_speed_kmh!r}")
        r = rules_lib.rules(rules, max_steps=max_steps, min_progress_kmh=min_progress_kmh,
                            no_progress_steps=no_progress_steps, offroad_ends=offroad_ends,
                            barrier_track_pos=barrier_track_pos)
        car = default_car() if car is None else car
        if gear_down_margin_kmh is not None:
            if not 0.0 <= gear_down_margin_kmh <= 20.0:
                raise ValueError("gear_down_margin_kmh: the gearbox's hysteresis in km/h, from "
                                 f"0 (none, gym_torcs' rule) to 20, got {gear_down_margin_kmh!r}")
            car = car.replace(gear_down_margin_kmh=jnp.float32(gear_down_margin_kmh))
        if tyre_slip is not None:
            car = with_tyre_slip(car, bool(tyre_slip))
        if dynamic is not None:
            car = with_dynamics(car, bool(dynamic))
        f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
        params = EnvParams(
            track=trk, car=car, rangefinder_angles=f(np.radians(angles)), dt=f(dt),
            max_steps=jnp.asarray(r.max_steps, jnp.int32),
            min_progress_kmh=f(r.min_progress_kmh),
            no_progress_steps=jnp.asarray(r.no_progress_steps, jnp.int32),
            offroad_ends=jnp.asarray(r.offroad_ends, bool),
            barrier_track_pos=f(r.barrier_track_pos),
            start_seg=jnp.zeros((n_starts,), jnp.int32), start_s=jnp.zeros((n_starts,)),
            start_pose=jnp.zeros((n_starts, 3)), start_u=jnp.zeros((n_starts,)),
            start_obs=jnp.zeros((n_starts, obs_lib.OBS_DIM)),
            car_spread=spread_pairs(car_spread, DYNAMIC_SPREAD_FIELDS if car.dynamic
                                    else SPREAD_FIELDS),
            walls=bool(walls),
        )
        frac = np.arange(n_starts) / n_starts if random_start else np.zeros(n_starts)
        speed = (np.arange(n_starts) * GOLDEN % 1.0) * start_speed_kmh / MS_TO_KMH
        return with_starts(params, f(frac * float(trk.length)), f(speed))

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Draw a start from the params' start table: (obs f32[29], state)."""
        k = jax.random.randint(key, (), 0, params.start_seg.shape[0])
        obs, state = self.reset_at(k, params)
        if params.car_spread:
            spread = jnp.asarray([v for _, v in params.car_spread], jnp.float32)
            u = jax.random.uniform(jax.random.fold_in(key, 1), spread.shape, minval=-1.0)
            state = state.replace(car_scale=1.0 + spread * u)
        return obs, state

    def reset_at(self, k: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Start k of the params' start table (e.g. to run a policy from chosen starts)."""
        return params.start_obs[k], _start_state(params, k)

    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
             ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict]:
        """One 0.02 s step with auto-reset; see the module docstring."""
        a = obs_lib.clip_action(jnp.asarray(action, jnp.float32), xp=jnp)
        car_p = params.car
        if params.car_spread:
            car_p = scale_car(car_p, tuple(n for n, _ in params.car_spread), state.car_scale)
        car = car_step(state.car, a, car_p, params.dt, state.off_road)
        seg, _, d, s, heading = localise(params.track, state.seg, car.x, car.y)
        if params.walls:
            car, d = walls_lib.hold(car, d, heading, walls_lib.walls_at(params.track, seg, s),
                                    car_p, params.dt)
        sn = sensors_at(params.track, car, seg, d, s, heading, params.rangefinder_angles)
        obs = sensors_obs(sn)
        half = 0.5 * params.track.length
        ds = (sn.s - state.s + half) % params.track.length - half
        ended, off, backwards, stuck, no_prog = rules_lib.check(
            sn.track_pos, sn.angle, sn.speed_x, state.no_progress, params, xp=jnp)
        barrier = rules_lib.past_barrier(sn.track_pos, params, xp=jnp) & (not params.walls)
        terminated = ended | barrier
        t = state.t + 1
        truncated = (t >= params.max_steps) & ~terminated
        reward = obs_lib.reward(sn.speed_x, sn.angle, sn.track_pos, xp=jnp)
        nxt = EnvState(car=car, seg=sn.seg, s=sn.s, t=t, no_progress=no_prog,
                       distance=state.distance + ds, off_road=off, car_scale=state.car_scale)
        obs_reset, st_reset = self.reset(key, params)
        # the auto-reset's selects read done for every obs and state value (car and episode
        # rules behind it): without this, about 1.7x the step's time on CPU
        done = _computed_once(terminated | truncated)
        state_out = jax.tree.map(lambda r, n: jnp.where(done, r, n), st_reset, nxt)
        info = {"terminal_obs": obs, "distance": ds, "distance_raced": nxt.distance,
                "off_track": off, "backwards": backwards, "no_progress": stuck,
                "barrier": barrier}
        return (jnp.where(done, obs_reset, obs), state_out, reward.astype(jnp.float32),
                terminated, truncated, info)


def _start_readings(params: EnvParams, s: jax.Array, speed: jax.Array
                    ) -> tuple[jax.Array, ...]:
    trk = params.track
    seg = jnp.clip(jnp.searchsorted(trk.s, s, side="right") - 1, 0, trk.n_seg - 1)
    u = s - trk.s[seg]
    x, y, h = centreline_pose(trk, seg, u)
    car = car_at_speed(x, y, h, speed, params.car)
    obs = sensors_obs(read_sensors(trk, car, seg, params.rangefinder_angles))
    return seg, jnp.stack([x, y, h]), obs


_start_readings_jit = jax.jit(jax.vmap(_start_readings, in_axes=(None, 0, 0)))


def with_starts(params: EnvParams, start_s: jax.Array, start_u: jax.Array | None = None
                ) -> EnvParams:
    """Fill the start table for arc lengths ``start_s`` [K] and speeds ``start_u`` [K] m/s
    (default: at rest) (host side; recompute it after changing the track, car or
    rangefinder angles)."""
    start_u = jnp.zeros_like(start_s) if start_u is None else start_u
    seg, pose, obs = _start_readings_jit(params, start_s, start_u)
    return params.replace(start_seg=seg, start_s=start_s, start_pose=pose, start_u=start_u,
                          start_obs=obs)


def stack_params(params: list[EnvParams]) -> EnvParams:
    """Stack EnvParams (e.g. of different tracks) on a leading axis, padding the tracks."""
    tr = [p.track for p in params]
    sizes = dict(n_seg=max(t.x.shape[0] for t in tr), n_line=max(t.line_a.shape[0] for t in tr),
                 n_arc=max(t.arc_c.shape[0] for t in tr),
                 w_line=max(t.line_win.shape[1] for t in tr),
                 w_arc=max(t.arc_win.shape[1] for t in tr),
                 n_loc=max(t.loc_offsets.shape[0] for t in tr))
    padded = [p.replace(track=pad_track(p.track, **sizes)) for p in params]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *padded)


def lap_length(params: EnvParams) -> float:
    """Track length (m) of unstacked params."""
    return float(params.track.length)


__all__ = ["JAX_CAR_OPTIONS", "EnvParams", "EnvState", "SimTrackEnv", "Sensors", "read_sensors",
           "sensors_at", "sensors_obs", "stack_params", "with_starts", "flying_starts",
           "lap_length"]
