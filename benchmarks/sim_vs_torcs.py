"""The JAX car (sim_track) against real TORCS's car1-trb1 (lockstep), manoeuvre by manoeuvre.

    python -m benchmarks.sim_vs_torcs [--quick]

Same inputs in both backends: a launch at full throttle from the grid (speed and gear every
0.5 s for 10 s), full braking from 100 and 200 km/h (stopping time and distance, speed
trace), coasting in gear from 200 km/h (drag and engine braking), rpm in each gear at fixed
speeds, and the project's scripted driver (``sim_track.scripted``) for a lap of Aalborg and
of Alpine-1 (lap time, distance), and a trained agent of issue 16's benchmark driving
Alpine-1 greedily (closed loop: mean and top speed, time at the shift thresholds; and its
greedy distance from the line on both tracks, TORCS against the JAX car), and the
scripted driver's steering at held speeds through Aalborg's first three corners (the
cornering limit per corner, and the path's trackPos in both backends), and a driver pressing
the car to Aalborg's left, then right wall at 50 km/h (TORCS's walls; the JAX car with
``walls``, ``sim_track.walls``: the trackPos it is held at, its speed there, its distance;
tolerances 5 %, 10 %, 10 %, this benchmark's own).
Straight-line manoeuvres run on e-track-2's 600 m start
straight (TORCS; the JAX car on a flat straight, steer 0; TORCS steers to the axis); both
gearboxes follow ``sim_track.gearbox``, except that TORCS reaches 200 km/h by shifting at
8500 rpm (the speed rule's gearbox hunts at 140 km/h under full throttle, see there) and
the JAX car starts those manoeuvres at TORCS's speed. The JAX car steps 0.02 s, TORCS at its
own period (0.020-0.022 s): traces are compared at the same simulated times.

Writes ``benchmarks/results/sim_vs_torcs.json`` (``metrics``: name, unit, torcs, jaxsim,
rel_error, tolerance, ok; ``elsewhere``: what another benchmark measures) and overlay plots
next to it. Tolerances are issue 13's: speed traces within 10 % at every sample (relative to
max(TORCS speed, 20 km/h), so a trace near standstill is not judged on km/h fractions),
stopping distances and the cornering limit within 10 %, rpm within 5 % in the same gear,
scripted lap times within 5 %.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import math
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from sim_track import car as car_lib
from sim_track import gearbox
from sim_track.env import SimTrackEnv, lap_length
from sim_track.scripted import scripted_action
from torcs_bridge import protocol
from torcs_bridge.client import EpisodeOver, ScrClient
from torcs_bridge.launcher import RaceConfig, TorcsProcess
from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results" / "sim_vs_torcs.json"
STRAIGHT = "e-track-2"
DT = 0.02
SHIFT_RPM = 8500.0  # SCR units (rad/s x 10): TORCS's way up to 200 km/h
# --tyre-slip / --dynamic: the env keywords of every JAX car of the run (set by main)
CAR_OPTIONS: dict[str, bool] = {}


def jax_car(**overrides: float) -> car_lib.CarParams:
    """The run's JAX car: car1-trb1's constants, with the tyre slip under --tyre-slip and the
    dynamic bicycle under --dynamic."""
    car = car_lib.with_tyre_slip(car_lib.default_car(**overrides),
                                 CAR_OPTIONS.get("tyre_slip", False))
    return car_lib.with_dynamics(car, CAR_OPTIONS.get("dynamic", False))


def jax_env_kw() -> dict[str, Any]:
    """SimTrackEnv.default_params keywords of the run's JAX car."""
    return dict(CAR_OPTIONS)


# ---- real TORCS ----------------------------------------------------------------------------
def torcs_run(track: str, policy, n_steps: int) -> list[dict[str, Any]]:
    """Drive one TORCS episode with ``policy(sensors, k) -> (steer, accel, brake, gear)``."""
    proc = TorcsProcess(RaceConfig(track=track, laps=3))
    cli = ScrClient(proc.port, alive=proc.alive, timeout_s=20)
    angles = tuple(-a for a in protocol.sobs.DEFAULT_RANGEFINDER_ANGLES_DEG)  # SCR: + right
    rec: list[dict[str, Any]] = []
    try:
        cli.identify(angles, timeout_s=30)
        s = cli.recv_sensors()
        for k in range(n_steps):
            cmd = policy(s, k)
            s = cli.step(*cmd)
            rec.append({"t": s["curLapTime"][0],
                        "v": s["speedX"][0], "vy": s["speedY"][0], "rpm": s["rpm"][0],
                        "gear": s["gear"][0], "dist": s["distRaced"][0],
                        "from_start": s["distFromStart"][0], "pos": s["trackPos"][0],
                        "cmd": cmd, "sensors": s})
        cli.end_episode(wait_s=2)
    except EpisodeOver:
        pass
    finally:
        cli.close()
        proc.close()
    return rec


def _axis(s) -> float:
    return max(-1.0, min(1.0, s["angle"][0] * 10 / math.pi - s["trackPos"][0] * 0.1))


def _rpm_gear(s) -> int:
    g = max(1, int(s["gear"][0]))
    return g + 1 if s["rpm"][0] > SHIFT_RPM and g < 6 else g


def _then(v0: float, after):
    """Full throttle (rpm shifts) until speedX >= v0, then ``after(s)``; records the onset."""
    st: dict[str, int] = {}

    def pol(s, k):
        if "k" not in st and s["speedX"][0] >= v0:
            st["k"] = k
        if "k" in st:
            return after(s)
        return _axis(s), 1.0, 0.0, _rpm_gear(s)
    return pol, st


# ---- the JAX car on a flat straight --------------------------------------------------------
def _flying(st: car_lib.CarState, car: car_lib.CarParams) -> car_lib.CarState:
    """``st`` with the tyre force that full throttle at its speed had settled to (TORCS's car
    arrives at a test's speed under full throttle, ``_then``), pose and speed unchanged; only
    the dynamic car's force lags (``CarState.f_long``)."""
    if not car.dynamic:
        return st
    full = jnp.asarray([0.0, 1.0, 0.0], jnp.float32)
    held = jax.lax.fori_loop(0, 10, lambda _, s: car_lib.car_step(s, full, car, jnp.float32(DT))
                             .replace(u=st.u, x=st.x), st)
    return st.replace(f_long=held.f_long)


@jax.jit
def _jax_straight(car, u0, acts, shift):
    st = car_lib.car_at_rest(0.0, 0.0, 0.0, car)
    st = jax.lax.cond(u0 > 0, lambda s: _flying(s.replace(
        u=u0, gear=gearbox.gear_for(3.6 * u0, xp=jnp), shift=shift), car),
        lambda s: s, st)

    def body(s, a):
        s = car_lib.car_step(s, a, car, jnp.float32(DT))
        return s, (3.6 * s.u, s.x, 10.0 * s.omega, s.gear)
    return jax.lax.scan(body, st, acts)[1]


def jax_straight(u0_kmh: float, accel: float, brake: float, n: int, neutral: bool = False,
                 car: car_lib.CarParams | None = None) -> dict[str, np.ndarray]:
    """Speed (km/h), distance, rpm, gear every DT under constant pedals; ``neutral``: the
    engine never drives (a shift held open: what the car does between two gears)."""
    acts = jnp.tile(jnp.asarray([0.0, accel, brake], jnp.float32), (n, 1))
    car = jax_car() if car is None else car
    v, x, rpm, g = _jax_straight(car, jnp.float32(u0_kmh / 3.6), acts,
                                 jnp.float32(1e9 if neutral else 0.0))
    return {"t": DT * np.arange(1, n + 1), "v": np.asarray(v), "dist": np.asarray(x),
            "rpm": np.asarray(rpm), "gear": np.asarray(g)}


# ---- metrics -------------------------------------------------------------------------------
def metric(name: str, unit: str, torcs: float, jaxsim: float, tol: float,
           rel: float | None = None) -> dict[str, Any]:
    """One entry of ``metrics``."""
    rel = abs(jaxsim - torcs) / max(abs(torcs), 1e-9) if rel is None else rel
    return {"name": name, "unit": unit, "torcs": float(torcs), "jaxsim": float(jaxsim),
            "rel_error": float(rel), "tolerance": tol, "ok": bool(rel <= tol)}


def trace_metric(name: str, t_s: np.ndarray, tv: np.ndarray, tt: np.ndarray, jv: np.ndarray,
                 jt: np.ndarray) -> dict[str, Any]:
    """Worst relative speed error over the sample times ``t_s``."""
    a, b = np.interp(t_s, tt, tv), np.interp(t_s, jt, jv)
    rel = np.abs(b - a) / np.maximum(np.abs(a), 20.0)
    m = metric(name, "km/h (worst sample)", float(a[np.argmax(rel)]), float(b[np.argmax(rel)]),
               0.10, float(rel.max()))
    m["samples"] = {"t_s": t_s.tolist(), "torcs": a.round(2).tolist(),
                    "jaxsim": b.round(2).tolist()}
    return m


def _stop(t: np.ndarray, v: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    i = int(np.argmax(v < 0.5))
    return float(t[i]), float(d[i])


def straight_line(quick: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Launch, braking from 100 and 200 km/h, coasting: metrics and traces for the plots."""
    out, traces = [], {}
    # launch from the grid, the shared gearbox in both
    rec = torcs_run(STRAIGHT, lambda s, k: (_axis(s), 1.0, 0.0,
                                            gearbox.gear_for_float(s["speedX"][0])), 500)
    tt, tv = np.array([r["t"] for r in rec]), np.array([r["v"] for r in rec])
    tg = np.array([r["gear"] for r in rec])
    j = jax_straight(0.0, 1.0, 0.0, 500)
    ts = np.arange(0.5, 10.01, 0.5)
    out.append(trace_metric("launch speed trace (0.5 s samples, 10 s)", ts, tv, tt, j["v"], j["t"]))
    gi = np.interp(ts, tt, tg).round(), np.interp(ts, j["t"], j["gear"]).round()
    out[-1]["samples"]["gear_torcs"], out[-1]["samples"]["gear_jaxsim"] = (
        gi[0].tolist(), gi[1].tolist())
    for t1 in (1.0, 5.0, 10.0):
        out.append(metric(f"launch speed at {t1:.0f} s", "km/h", float(np.interp(t1, tt, tv)),
                          float(np.interp(t1, j["t"], j["v"])), 0.10))
    traces["launch"] = (tt, tv, j["t"], j["v"])
    for v0, n in ((100.0, 400), (200.0, 900)):
        pol, st = _then(v0, lambda s: (_axis(s), 0.0, 1.0,
                                       gearbox.gear_for_float(s["speedX"][0])))
        rec = torcs_run(STRAIGHT, pol, n)
        k0 = st["k"]
        r0 = rec[k0 - 1]  # the message the braking decision saw
        tt = np.array([r["t"] for r in rec[k0:]]) - r0["t"]
        tv = np.array([r["v"] for r in rec[k0:]])
        td = np.array([r["dist"] for r in rec[k0:]]) - r0["dist"]
        j = jax_straight(r0["v"], 0.0, 1.0, int(4.0 / DT))
        t_stop, d_stop = _stop(tt, tv, td)
        j_stop, jd_stop = _stop(j["t"], j["v"], j["dist"])
        tag = f"{r0['v']:.0f} km/h"
        out.append(metric(f"full brake from {tag}: stopping distance", "m", d_stop, jd_stop, 0.10))
        out.append(metric(f"full brake from {tag}: stopping time", "s", t_stop, j_stop, 0.10))
        ts = np.arange(0.25, t_stop, 0.25)
        out.append(trace_metric(f"full brake from {tag}: speed trace (0.25 s)", ts, tv, tt,
                                j["v"], j["t"]))
        traces[f"brake{v0:.0f}"] = (tt, tv, j["t"], j["v"])
    pol, st = _then(200.0, lambda s: (_axis(s), 0.0, 0.0,
                                      gearbox.gear_for_float(s["speedX"][0])))
    rec = torcs_run(STRAIGHT, pol, 880)
    k0 = st["k"]
    r0 = rec[k0 - 1]
    tt = np.array([r["t"] for r in rec[k0:]]) - r0["t"]
    tv = np.array([r["v"] for r in rec[k0:]])
    j = jax_straight(r0["v"], 0.0, 0.0, int(8.0 / DT))
    ts = np.arange(0.5, min(8.0, tt[-1]) + 1e-6, 0.5)
    out.append(trace_metric("coasting in gear from 200 km/h: speed trace (0.5 s, 8 s)", ts, tv,
                            tt, j["v"], j["t"]))
    traces["coast200"] = (tt, tv, j["t"], j["v"])
    # the same in neutral (TORCS gear 0; the JAX car with its drive cut, as during a shift):
    # drag and rolling alone, without engine braking
    pol, st = _then(200.0, lambda s: (_axis(s), 0.0, 0.0, 0))
    rec = torcs_run(STRAIGHT, pol, 700)
    k0 = st["k"]
    r0 = rec[k0 - 1]
    tt = np.array([r["t"] for r in rec[k0:]]) - r0["t"]
    tv = np.array([r["v"] for r in rec[k0:]])
    j = jax_straight(r0["v"], 0.0, 0.0, int(4.0 / DT), neutral=True)
    ts = np.arange(0.5, min(4.0, tt[-1]) + 1e-6, 0.5)
    out.append(trace_metric("coasting in neutral from 200 km/h: speed trace (0.5 s, 4 s)", ts,
                            tv, tt, j["v"], j["t"]))
    return out, traces


def rpm_in_gears(quick: bool) -> list[dict[str, Any]]:
    """Hold a speed in each gear (P control on the throttle): engine rpm (SCR units)."""
    out = []
    car = jax_car()
    for tgt in (30.0, 65.0, 95.0, 125.0, 155.0, 185.0):
        g_tgt = gearbox.gear_for_float(tgt)

        def pol(s, k, tgt=tgt, g_tgt=g_tgt):
            v = s["speedX"][0]
            g = g_tgt if v > tgt - 4 else _rpm_gear(s)
            return _axis(s), min(1.0, max(0.0, 0.5 + 0.2 * (tgt - v))), 0.0, g
        rec = torcs_run(STRAIGHT, pol, 700 if quick else 900)
        tail = rec[-50:]
        tv = float(np.mean([r["v"] for r in tail]))
        trpm = float(np.mean([r["rpm"] for r in tail]))
        tacc = float(np.mean([r["cmd"][1] for r in tail]))
        # the JAX car at the same speed, gear and throttle: one step from steady state
        st = car_lib.car_at_rest(0.0, 0.0, 0.0, car).replace(
            u=jnp.float32(tv / 3.6), gear=jnp.int32(g_tgt), shift=jnp.float32(0.0))
        nxt = car_lib.car_step(st, jnp.asarray([0.0, tacc, 0.0], jnp.float32), car,
                               jnp.float32(DT))
        out.append(metric(f"rpm in gear {g_tgt} at {tv:.1f} km/h (throttle {tacc:.2f})",
                          "SCR rpm (rad/s x 10)", trpm, 10.0 * float(nxt.omega), 0.05))
    return out


def scripted_laps(quick: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """sim_track.scripted's driver for a lap in both backends: lap time and distance."""
    out, traces = [], {}
    act = jax.jit(scripted_action)
    env = SimTrackEnv()
    step = jax.jit(env.step)
    for track in ("aalborg", "alpine-1"):
        params = env.default_params(track, rules="reference", max_steps=20_000,
                                    no_progress_steps=0, **jax_env_kw())
        length = lap_length(params)
        n_max = int(400.0 / DT)
        obs, st = env.reset(jax.random.key(0), params)
        jd, jpos, jvy = [], [], []
        for k in range(n_max):
            obs, st, r, term, trunc, info = step(jax.random.key(k), st, act(obs), params)
            jd.append(float(info["distance_raced"]))
            jpos.append(float(obs[20]))
            jvy.append(float(obs[22]) * 300.0)
            if jd[-1] >= length or bool(term):
                break
        j_time = DT * len(jd)
        j_done = jd[-1] >= length

        def pol(s, k):
            a = np.asarray(act(jnp.asarray(protocol.sensors_to_obs(s), jnp.float32)))
            return float(a[0]), float(a[1]), float(a[2]), gearbox.gear_for_float(s["speedX"][0])
        lap_steps = int(400.0 / 0.02)
        rec = []
        proc_rec = torcs_run(track, lambda s, k: pol(s, k), lap_steps)
        for r in proc_rec:
            rec.append(r)
            if r["dist"] >= length:
                break
        t_time = rec[-1]["t"]
        t_done = rec[-1]["dist"] >= length
        name = f"scripted driver, {track}: lap time"
        if t_done and j_done:
            out.append(metric(name, "s", t_time, j_time, 0.05))
        else:
            out.append({"name": name, "unit": "s", "torcs": t_time if t_done else None,
                        "jaxsim": j_time if j_done else None, "rel_error": None,
                        "tolerance": 0.05, "ok": False,
                        "note": "a backend did not finish the lap"})
        out.append(metric(f"scripted driver, {track}: distance in the lap's steps", "m",
                          rec[-1]["dist"], jd[-1], 0.05))
        t_vy = np.abs([r["vy"] for r in rec])
        out.append({"name": f"scripted driver, {track}: |speedY| 95th percentile",
                    "unit": "km/h", "torcs": float(np.percentile(t_vy, 95)),
                    "jaxsim": float(np.percentile(np.abs(jvy), 95)), "rel_error": None,
                    "tolerance": None, "ok": None, "note": "reported, no tolerance"})
        traces[track] = (np.array([r["dist"] for r in rec]), np.array([r["pos"] for r in rec]),
                         np.array(jd), np.array(jpos),
                         np.array([r["t"] for r in rec]), np.array([r["v"] for r in rec]),
                         DT * np.arange(1, len(jd) + 1))
    return out, traces


# issue 16's best recipe on this car (64-unit nets, 300k steps); whale 2 laps Aalborg on it
AGENT = Path(__file__).parent / "results" / "agents" / (
    "learning_car2_sfpb_ref_rules_buf300k_300k.agent.msgpack")
AGENT_WHALE = 2
# the same recipe and budget trained with the gearbox's 3 km/h hysteresis (--gear-down-margin
# 3); whale 1, the first of its whales to lap Aalborg on the JAX car, driven with it
HYST_AGENT = AGENT.with_name("learning_gear3_sfpb_ref_rules_buf300k_300k.agent.msgpack")
HYST_AGENT_WHALE = 1
# the same with the JAX car's tyre slip too (--tyre-slip); whale 1, the first to lap Aalborg
SLIP_AGENT = AGENT.with_name("learning_slip3_sfpb_ref_rules_buf300k_300k.agent.msgpack")
SLIP_AGENT_WHALE = 1
# trained on the dynamic bicycle (--dynamic-car, seeds 0-5), 300k; whale 1, the first to lap
DYN_AGENT = AGENT.parent / "dynamic" / "learning_dyn6_sfpb_ref_rules_300000.agent.msgpack"
DYN_AGENT_WHALE = 1


def agent_closed_loop(quick: bool, agent_path: Path = AGENT, whale: int = AGENT_WHALE
                      ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """A trained agent (issue 16's benchmark) greedily from Alpine-1's start line in both
    backends: its mean and top speed, and the steps spent within 1 km/h of a shift threshold
    (where a car at part throttle can hunt between two gears)."""
    import torcs_bridge
    from ddpg_jax.checkpoint import load_agent
    from ddpg_jax.networks import actor_apply

    ag = load_agent(agent_path)
    actor = jax.tree_util.tree_map(lambda x: jnp.asarray(x[whale]), ag.actor)
    act = jax.jit(lambda o: actor_apply(actor, o, ag.config))
    n = 1500 if quick else 3000
    env = SimTrackEnv()
    params = env.default_params("alpine-1", max_steps=n, **jax_env_kw())
    step = jax.jit(env.step)
    obs, st = env.reset(jax.random.key(0), params)
    jv = []
    for k in range(n):
        jv.append(float(obs[21]) * 300.0)
        obs, st, r, term, trunc, info = step(jax.random.key(k), st, act(obs), params)
        if bool(term | trunc):
            break
    tenv = torcs_bridge.TorcsEnv(track="alpine-1", max_steps=n)
    try:
        obs, _ = tenv.reset(seed=0)
        tv = []
        for _ in range(n):
            tv.append(float(obs[21]) * 300.0)
            obs, r, term, trunc, _ = tenv.step(np.asarray(act(jnp.asarray(obs, jnp.float32))))
            if term or trunc:
                break
    finally:
        tenv.close()
    jv, tv = np.asarray(jv), np.asarray(tv)
    tag = f"trained agent, alpine-1, {n} greedy steps"

    def near(v: np.ndarray) -> float:
        return float(np.mean(np.min(np.abs(v[:, None] - np.asarray(gearbox.GEAR_UP_KMH)), 1) < 1))

    out = [metric(f"{tag}: mean speed", "km/h", float(tv.mean()), float(jv.mean()), 0.10),
           metric(f"{tag}: top speed", "km/h", float(tv.max()), float(jv.max()), 0.10),
           {"name": f"{tag}: share of steps within 1 km/h of a shift threshold", "unit": "1",
            "torcs": near(tv), "jaxsim": near(jv), "rel_error": None, "tolerance": None,
            "ok": None, "note": f"reported, no tolerance; agent {agent_path.name} #{whale}"}]
    return out, {"agent": (DT * np.arange(len(tv)), tv, DT * np.arange(len(jv)), jv)}


def transfer_ratio_metric(name: str, torcs_m: float, jax_m: float) -> dict[str, Any]:
    """Issue 13's transfer point: the greedy distance in TORCS at least 80 % of the JAX
    car's (rel_error: the shortfall below the JAX car's distance, 0 when TORCS drives as far
    or farther)."""
    rel = max(0.0, 1.0 - torcs_m / jax_m) if jax_m > 0 else 1.0
    return {"name": name, "unit": "m", "torcs": float(torcs_m), "jaxsim": float(jax_m),
            "rel_error": float(rel), "tolerance": 0.2, "ok": bool(rel <= 0.2)}


def agent_transfer(quick: bool, agent_path: Path = AGENT, whale: int = AGENT_WHALE,
                   margin: float = 0.0, car: str = "") -> list[dict[str, Any]]:
    """The trained agent's greedy episode from the start line of each track in both backends
    (the paper's rules; up to 10,000 steps, --quick 2,000), as benchmarks.agent_transfer
    drives it, with ``margin`` km/h of gearbox hysteresis in both: TORCS's distance against
    the JAX car's. ``car``: the JAX car option it was trained with ("tyre_slip" or
    "dynamic"; "": the run's car)."""
    from benchmarks.agent_transfer import drive

    n = 2_000 if quick else 10_000
    kw = ({"gear_down_margin_kmh": margin} if margin else {}) | (
        {car: True} if car else jax_env_kw())
    row = drive(agent_path, n, kw)[whale]
    tag = f", both gearboxes with {margin:g} km/h of hysteresis" if margin else ""
    tag += {"tyre_slip": ", trained and driven on the JAX car with tyre slip",
            "dynamic": ", trained and driven on the JAX car's dynamic bicycle", "": ""}[car]
    return [transfer_ratio_metric(
        f"trained agent, {name}, greedy from the line ({n:,} steps at most){tag}: distance",
        row[f"torcs_{key}_distance_m"], row[f"jaxsim_{key}_distance_m"])
        for name, key in (("aalborg", "aalborg"), ("alpine-1", "alpine"))]


# Aalborg's first corners (centreline radius; sim_track.tracks sub-segments): the windows of
# distance raced over which the cornering manoeuvre takes each one's largest |trackPos|
CORNERS = {"Aalborg corner 1 (right, r 12 m, 180-196 m)": (150.0, 300.0),
           "Aalborg corner 2 (left, r 15 m, 365-389 m)": (340.0, 440.0),
           "Aalborg corner 3 (right, r 15 m, 457-493 m)": (440.0, 520.0)}
CORNER_END_M = 520.0


def _hold(v_kmh: float):
    """The scripted driver holding v through every corner (its corner speed set above v)."""
    return lambda o: scripted_action(o, vmax_kmh=v_kmh, corner_ms=v_kmh / 3.6 + 10.0)


@jax.jit
def _jax_hold(params, v_kmh):
    env = SimTrackEnv()
    obs, st = env.reset(jax.random.key(0), params)

    def body(c, _):
        obs, st, done = c
        obs2, st2, r, term, trunc, info = env.step(jax.random.key(0), st, _hold(v_kmh)(obs),
                                                   params)
        done2 = done | term | (info["distance_raced"] >= CORNER_END_M)
        return (obs2, st2, done2), (info["distance_raced"], info["terminal_obs"][20], done)
    return jax.lax.scan(body, (obs, st, jnp.bool_(False)), None, length=int(40.0 / DT))[1]


def _max_pos(d: np.ndarray, pos: np.ndarray, lo: float, hi: float) -> float | None:
    m = (d >= lo) & (d < hi)
    return float(np.abs(pos[m]).max()) if m.any() else None


def _limit(speeds: list[float], maxpos: list[float | None]) -> float | None:
    """The highest speed of the ladder below which every run kept |trackPos| <= 1."""
    best = None
    for v, p in zip(speeds, maxpos, strict=True):
        if p is None or p > 1.0:
            break
        best = v
    return best


def _rms_pos_diff(td: np.ndarray, tp: np.ndarray, jd: np.ndarray, jp: np.ndarray) -> float:
    """RMS trackPos difference at TORCS's distances past 150 m where TORCS is on the road."""
    on = (td >= 150.0) & (td < min(jd[-1], CORNER_END_M)) & (np.abs(tp) < 1.0)
    return float(np.sqrt(np.mean((np.interp(td[on], jd, jp) - tp[on]) ** 2)))


def _jax_path(params, v: float) -> tuple[np.ndarray, np.ndarray]:
    jd, jp, jdone = (np.asarray(x) for x in _jax_hold(params, jnp.float32(v)))
    return jd[~jdone], jp[~jdone]


def cornering(quick: bool, understeer_grid: list[float] | None = None
              ) -> tuple[list[dict[str, Any]], dict[str, Any], list[dict]]:
    """Steady speed through Aalborg's first three corners in both backends: the scripted
    driver's steering, holding a ladder of speeds (no braking for the corners), under the
    reference rules (the JAX car stops at its barrier stand-in, TORCS at its walls). Per
    corner the cornering limit, the highest speed held with |trackPos| <= 1, and the RMS
    trackPos difference along the path where TORCS is on the road. ``understeer_grid``:
    also that difference, mean over the speeds, for JAX cars with each understeer gradient
    (how ``sim_track.car.UNDERSTEER`` was fitted; a metric row per value)."""
    speeds = [50.0, 60.0, 65.0, 70.0] if quick else [40.0, 45.0, 50.0, 55.0, 60.0, 62.5,
                                                      65.0, 67.5, 70.0, 72.5, 75.0]
    params = SimTrackEnv().default_params("aalborg", rules="reference", max_steps=20_000,
                                          no_progress_steps=0, **jax_env_kw())
    table, rms, traces = [], [], {}
    grid_rms: dict[float, list[float]] = {k: [] for k in understeer_grid or []}
    for v in speeds:
        act = jax.jit(_hold(v))

        def pol(s, k, act=act):
            a = np.asarray(act(jnp.asarray(protocol.sensors_to_obs(s), jnp.float32)))
            return float(a[0]), float(a[1]), float(a[2]), gearbox.gear_for_float(s["speedX"][0])
        rec = []
        for r in torcs_run("aalborg", pol, int(60.0 / DT)):
            rec.append(r)
            if r["dist"] >= CORNER_END_M:
                break
        td = np.array([r["dist"] for r in rec])
        tp = np.array([r["pos"] for r in rec])
        jd, jp = _jax_path(params, v)
        row = {"speed_kmh": v}
        for name, (lo, hi) in CORNERS.items():
            row[name] = {"torcs": _max_pos(td, tp, lo, hi), "jaxsim": _max_pos(jd, jp, lo, hi)}
        rms.append(_rms_pos_diff(td, tp, jd, jp))
        row["trackpos_rms_diff"] = rms[-1]
        for k, vals in grid_rms.items():
            car = params.car.replace(understeer=jnp.float32(k))
            vals.append(_rms_pos_diff(td, tp, *_jax_path(params.replace(car=car), v)))
        table.append(row)
        traces[v] = (td, tp, jd, jp)
    out = []
    for name in CORNERS:
        lim = [_limit(speeds, [r[name][b] for r in table]) for b in ("torcs", "jaxsim")]
        m = f"{name}: cornering limit (highest held speed with |trackPos| <= 1)"
        if None in lim:
            out.append({"name": m, "unit": "km/h", "torcs": lim[0], "jaxsim": lim[1],
                        "rel_error": None, "tolerance": 0.10, "ok": False,
                        "note": "a backend left the road at every speed of the ladder"})
        else:
            out.append(metric(m, "km/h", lim[0], lim[1], 0.10))
    out.append({"name": "Aalborg's first 520 m at held speeds: RMS trackPos difference where "
                        "TORCS is on the road (mean over the speeds)", "unit": "1",
                "torcs": None, "jaxsim": float(np.mean(rms)), "rel_error": None,
                "tolerance": None, "ok": None, "note": "reported; the understeer fit's "
                                                      "criterion (sim_track.car)"})
    for k, vals in grid_rms.items():
        out.append({"name": f"understeer grid: RMS trackPos difference with understeer {k:g}",
                    "unit": "1", "torcs": None, "jaxsim": float(np.mean(vals)),
                    "rel_error": None, "tolerance": None, "ok": None,
                    "note": "--understeer-grid"})
    return out, {"cornering": traces}, table


def plots(traces: dict[str, Any], folder: Path) -> list[str]:
    """Overlay PNGs: speed vs time per manoeuvre; track position along each lap."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    fig, axes = plt.subplots(2, 3, figsize=(15, 7))
    keys = ("launch", "brake100", "brake200", "coast200", "agent")
    for ax, key in zip(axes.flat[:len(keys)], keys, strict=True):
        tt, tv, jt, jv = traces[key]
        ax.plot(tt, tv, label="TORCS car1-trb1")
        ax.plot(jt, jv, "--", label="JAX car")
        ax.set(title=key, xlabel="t (s)", ylabel="speedX (km/h)")
        ax.set_xlim(0, max(tt[-1] if key != "brake200" else 3.0, 1.0))
        ax.legend()
    ax = axes.flat[-1]
    tt, tv, jt, jv_default, jv_scrub, jv_dynamic = traces["weave"]
    ax.plot(tt, tv, label="TORCS car1-trb1")
    ax.plot(jt, jv_default, "--", label="JAX car")
    ax.plot(jt, jv_scrub, ":", label="JAX car with tyre slip")
    ax.plot(jt, jv_dynamic, "-.", label="JAX car, dynamic bicycle")
    amp, half = WAVES[-1]
    ax.set(title=f"weaving (steer +/-{amp:g} every {half} steps)", xlabel="t (s)",
           ylabel="speedX (km/h)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(folder / "sim_vs_torcs_speed.png", dpi=90)
    plt.close(fig)
    names.append("sim_vs_torcs_speed.png")
    fig, axes = plt.subplots(2, 2, figsize=(12, 7))
    for col, track in enumerate(("aalborg", "alpine-1")):
        td, tp, jd, jp, tt, tv, jt = traces[track]
        axes[0, col].plot(td, tp, label="TORCS")
        axes[0, col].plot(jd, jp, "--", label="JAX car")
        axes[0, col].set(title=f"{track}: scripted lap", xlabel="distance (m)",
                         ylabel="trackPos")
        axes[0, col].legend()
        axes[1, col].plot(td, tv, label="TORCS")
        axes[1, col].set(xlabel="distance (m)", ylabel="speedX (km/h)")
    fig.tight_layout()
    fig.savefig(folder / "sim_vs_torcs_laps.png", dpi=90)
    plt.close(fig)
    names.append("sim_vs_torcs_laps.png")
    if "cornering" in traces:
        fig, ax = plt.subplots(figsize=(10, 4.5))
        for i, (v, (td, tp, jd, jp)) in enumerate(sorted(traces["cornering"].items())):
            c = f"C{i % 10}"
            ax.plot(td, tp, color=c, label=f"{v:g} km/h TORCS")
            ax.plot(jd, jp, "--", color=c, label=f"{v:g} km/h JAX car")
        ax.axhline(1.0, color="k", lw=0.5)
        ax.axhline(-1.0, color="k", lw=0.5)
        ax.set(title="Aalborg at held speeds (scripted steering)", xlabel="distance (m)",
               ylabel="trackPos", xlim=(100, CORNER_END_M), ylim=(-1.7, 1.7))
        ax.legend(fontsize=6, ncol=2)
        fig.tight_layout()
        fig.savefig(folder / "sim_vs_torcs_cornering.png", dpi=90)
        plt.close(fig)
        names.append("sim_vs_torcs_cornering.png")
    return names


def part_throttle(quick: bool, pedals=((0.7, 0.0), (0.7, 0.021), (1.0, 0.021)),
                  margin: float = 0.0) -> list[dict[str, Any]]:
    """From the grid at constant part pedals, the shared gearbox (``margin`` km/h of
    hysteresis in both backends): accel 0.7 alone, and with the 2 % brake that sigmoid brake
    heads never quite release (issue 16's trained actors: brake ~0.02), which holds the car
    at a shift threshold."""
    out = []
    n = 750 if quick else 1000
    car = jax_car(gear_down_margin_kmh=margin)
    tag = f", both gearboxes with {margin:g} km/h of hysteresis" if margin else ""
    for accel, brake in pedals:
        gear = _hysteresis_gear(margin)
        rec = torcs_run(STRAIGHT, lambda s, k, a=accel, b=brake, g=gear: (_axis(s), a, b, g(s)),
                        n)
        tt, tv = np.array([r["t"] for r in rec]), np.array([r["v"] for r in rec])
        j = jax_straight(0.0, accel, brake, n, car=car)
        for t1 in (5.0, n * DT - 1.0):
            out.append(metric(f"accel {accel}, brake {brake} from the grid: speed at "
                              f"{t1:.0f} s{tag}", "km/h", float(np.interp(t1, tt, tv)),
                              float(np.interp(t1, j["t"], j["v"])), 0.10))
    return out


HYSTERESIS_KMH = 3.0


def _hysteresis_gear(margin: float):
    """A TORCS policy's gear from the shared rule with hysteresis (it keeps the last gear)."""
    last = {"gear": 1}

    def gear(s) -> int:
        last["gear"] = gearbox.gear_for_float(s["speedX"][0], last["gear"], margin)
        return last["gear"]
    return gear


def gearbox_hysteresis(quick: bool, margin: float = HYSTERESIS_KMH) -> list[dict[str, Any]]:
    """The launch, full throttle with a 2.1 % brake and part_throttle's accel 0.7 rows from
    the grid with the gearbox's hysteresis (``gear_down_margin_kmh``) in both backends.
    Without it both cars hunt at shift thresholds (a knife edge: which side of it a car ends
    on decides the trace); with it the traces measure the cars."""
    out = []
    n = 700
    car = jax_car(gear_down_margin_kmh=margin)
    for accel, brake in ((1.0, 0.0), (1.0, 0.021)):
        gear = _hysteresis_gear(margin)
        rec = torcs_run(STRAIGHT, lambda s, k, a=accel, b=brake, g=gear: (_axis(s), a, b, g(s)),
                        n)
        tt, tv = np.array([r["t"] for r in rec]), np.array([r["v"] for r in rec])
        j = jax_straight(0.0, accel, brake, n, car=car)
        ts = np.arange(0.5, 14.01, 0.5) if brake else np.arange(0.5, 10.01, 0.5)
        what = "launch speed trace (0.5 s samples, 10 s)" if not brake else \
            f"accel {accel}, brake {brake} from the grid: speed trace (0.5 s, 14 s)"
        out.append(trace_metric(f"{what}, both gearboxes with {margin:g} km/h of hysteresis",
                                ts, tv, tt, j["v"], j["t"]))
    return out + part_throttle(quick, ((0.7, 0.0), (0.7, 0.021)), margin)


WAVES = ((0.3, 5), (0.6, 5), (1.0, 3), (1.0, 10))  # steer amplitude, half period in steps
WEAVE_ACCEL, WEAVE_S = 0.9, 11.5


def _jax_steered(car, steer: np.ndarray, accel: float) -> np.ndarray:
    """The JAX car's speed (km/h) every DT under a given steer sequence from the grid."""
    n = len(steer)
    acts = jnp.asarray(np.stack([steer, np.full(n, accel), np.zeros(n)], 1), jnp.float32)
    return np.asarray(_jax_straight(car, jnp.float32(0.0), acts, jnp.float32(0.0))[0])


def weaving(quick: bool, margin: float = HYSTERESIS_KMH
            ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """A weaving steer: accel 0.9 from the grid with a steer square wave (``WAVES``) on top of
    TORCS's steering to the axis, the JAX car given TORCS's steer commands; the speed at
    11.5 s, for the default JAX car and the one with tyre slip (``with_tyre_slip``), and
    without the wave as the reference. Both gearboxes with ``margin`` km/h of hysteresis, so
    that no car hunts at a shift threshold (the trained agents steer this way: bang-bang,
    switching every few steps). Traces: the widest wave, for the plot."""
    out, traces = [], {}
    n = int(WEAVE_S / 0.0205)
    cars = {"default JAX car": car_lib.default_car(gear_down_margin_kmh=margin),
            "JAX car with tyre slip": car_lib.with_tyre_slip(
                car_lib.default_car(gear_down_margin_kmh=margin)),
            "JAX car with the dynamic bicycle": car_lib.with_dynamics(
                car_lib.default_car(gear_down_margin_kmh=margin))}
    for amp, half in ((0.0, 1),) + WAVES:
        gear = _hysteresis_gear(margin)
        rec = torcs_run(STRAIGHT, lambda s, k, a=amp, h=half, g=gear: (
            max(-1.0, min(1.0, _axis(s) + (a if (k // h) % 2 == 0 else -a))), WEAVE_ACCEL,
            0.0, g(s)), n)
        tt, tv = np.array([r["t"] for r in rec]), np.array([r["v"] for r in rec])
        steer = np.array([r["cmd"][0] for r in rec])
        what = (f"weaving, steer +/-{amp:g} every {half} steps" if amp else "no weaving")
        jvs = []
        for label, car in cars.items():
            jv = _jax_steered(car, steer, WEAVE_ACCEL)
            jvs.append(jv)
            out.append(metric(f"{what}, accel {WEAVE_ACCEL} from the grid: speed at "
                              f"{WEAVE_S:g} s ({label})", "km/h",
                              float(np.interp(WEAVE_S, tt, tv)),
                              float(np.interp(WEAVE_S, DT * np.arange(1, n + 1), jv)), 0.10))
        if (amp, half) == WAVES[-1]:
            traces["weave"] = (tt, tv, DT * np.arange(1, n + 1), *jvs)
    return out, traces


PEDALS = ((1.0, 0.0), (0.7, 0.0), (0.7, 0.021), (1.0, 0.021), (0.4, 0.0))


WALL_HUG_KMH = 50.0


def _hug(s, target: float) -> tuple[float, float, float, int]:
    """The wall-hugging driver: steer toward trackPos ``target`` (beyond the walls), hold
    WALL_HUG_KMH; automatic gears."""
    steer = max(-1.0, min(1.0, s["angle"][0] * 10 / math.pi - (s["trackPos"][0] - target) * 0.1))
    return steer, 1.0 if s["speedX"][0] < WALL_HUG_KMH else 0.0, 0.0, _rpm_gear(s)


@functools.partial(jax.jit, static_argnums=2)
def _jax_hug(params, target, n):
    env = SimTrackEnv()
    obs, st = env.reset(jax.random.key(0), params)

    def body(c, _):
        obs, st = c
        ang, pos, v = obs[0] * jnp.pi, obs[20], obs[21] * 300.0
        steer = jnp.clip(ang * 10 / jnp.pi - (pos - target) * 0.1, -1.0, 1.0)
        a = jnp.stack([steer, jnp.where(v < WALL_HUG_KMH, 1.0, 0.0), 0.0])
        obs2, st2, _, _, _, info = env.step(jax.random.key(0), st, a, params)
        return (obs2, st2), (info["distance_raced"], info["terminal_obs"][20],
                             info["terminal_obs"][21] * 300.0)
    return jax.lax.scan(body, (obs, st), None, length=n)[1]


def walls(quick: bool) -> list[dict[str, Any]]:
    """Aalborg's walls: the same driver pressing the car to the left, then the right wall
    at 50 km/h (TORCS; the JAX car with ``walls``): the trackPos it is held at, its speed
    along the wall, and the distance it covers."""
    n = 3000 if quick else 9000
    params = SimTrackEnv().default_params("aalborg", rules="reference", walls=True,
                                          max_steps=100_000, car=jax_car(), **jax_env_kw())
    out = []
    for side, target in (("left", 5.0), ("right", -5.0)):
        rec = torcs_run("aalborg", lambda s, k, t=target: _hug(s, t), n)
        td = np.array([r["dist"] for r in rec])
        tp = np.array([r["pos"] for r in rec])
        tv = np.array([r["v"] for r in rec])
        jd, jp, jv = (np.asarray(a) for a in _jax_hug(params, jnp.float32(target), n))
        held = np.abs(tp) > 1.0  # TORCS's car off the road, at or toward the wall
        jp_at = np.interp(td[held], jd, jp)
        name = f"walls, Aalborg {side}, pressed at {WALL_HUG_KMH:g} km/h"
        out.append(metric(f"{name}: median |trackPos| off the road", "trackPos",
                          float(np.median(np.abs(tp[held]))),
                          float(np.median(np.abs(jp_at))), 0.05))
        out[-1]["median_abs_diff"] = float(np.median(np.abs(jp_at - tp[held])))
        out.append(metric(f"{name}: median speed off the road", "km/h",
                          float(np.median(tv[held])),
                          float(np.median(np.interp(td[held], jd, jv))), 0.10))
        out.append(metric(f"{name}: distance in {n} steps", "m", float(td[-1]),
                          float(jd[-1]), 0.10))
        stop = _first_stop(td, tv)
        if stop is not None:  # where a wall stopped TORCS's car (or the JAX car's last metre)
            jstop = _first_stop(jd, jv)
            out.append(metric(f"{name}: where the car first stops at a wall", "m", stop,
                              jd[-1] if jstop is None else jstop, 0.05))
    return out


def _first_stop(d: np.ndarray, v: np.ndarray) -> float | None:
    """The distance at which the car, once past 30 km/h, first falls below 2 km/h."""
    moving = np.flatnonzero(v > 30.0)
    if moving.size == 0:
        return None
    slow = np.flatnonzero(v[moving[0]:] < 2.0)
    return None if slow.size == 0 else float(d[moving[0] + slow[0]])


def worst_trace_error(tt: np.ndarray, tv: np.ndarray, jt: np.ndarray, jv: np.ndarray,
                      t_end: float) -> float:
    """trace_metric's worst relative speed error at 0.5 s samples up to ``t_end``."""
    ts = np.arange(0.5, min(t_end, tt[-1]) + 1e-6, 0.5)
    return trace_metric("", ts, tv, tt, jv, jt)["rel_error"]


def rolling_fit(grid: list[float]) -> list[dict[str, Any]]:
    """How ``sim_track.car.ROLLING`` was fitted: TORCS traces of constant pedals from the
    grid (20 s, ``PEDALS``, the shared gearbox) and of coasting in neutral from 100 and
    200 km/h and in gear from 200 km/h; for each rolling value the JAX car's worst sample
    error per manoeuvre and their mean (a metric row per value)."""
    if not grid:
        return []
    runs = []
    for a, b in PEDALS:
        rec = torcs_run(STRAIGHT, lambda s, k, a=a, b=b: (
            _axis(s), a, b, gearbox.gear_for_float(s["speedX"][0])), 1000)
        runs.append((f"accel {a} brake {b}", rec, 0.0, a, b, False, 20.0))
    for v0, neutral, t_end in ((200.0, True, 8.0), (100.0, True, 14.0), (200.0, False, 8.0)):
        gear = (lambda s: 0) if neutral else (lambda s: gearbox.gear_for_float(s["speedX"][0]))
        pol, st = _then(v0, lambda s, g=gear: (_axis(s), 0.0, 0.0, g(s)))
        rec = torcs_run(STRAIGHT, pol, 1000)
        rec = [dict(r, t=r["t"] - rec[st["k"] - 1]["t"]) for r in rec[st["k"] - 1:]]
        runs.append((f"coast {'neutral' if neutral else 'in gear'} from {v0:.0f}", rec,
                     rec[0]["v"], 0.0, 0.0, neutral, t_end))
    out = []
    for rolling in grid:
        car = jax_car(rolling=rolling)
        errs = {}
        for name, rec, u0, accel, brake, neutral, t_end in runs:
            j = jax_straight(u0, accel, brake, int(t_end / DT), neutral, car)
            errs[name] = worst_trace_error(np.array([r["t"] for r in rec]),
                                           np.array([r["v"] for r in rec]), j["t"], j["v"],
                                           t_end)
        out.append({"name": f"rolling grid: mean worst speed error with rolling {rolling:g}",
                    "unit": "1", "torcs": None, "jaxsim": float(np.mean(list(errs.values()))),
                    "rel_error": None, "tolerance": None, "ok": None,
                    "per_manoeuvre": errs, "note": "--rolling-grid"})
    return out


def main() -> None:
    """Run everything, write the JSON and the plots."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true", help="shorter holds (about a minute)")
    ap.add_argument("--understeer-grid", default="", metavar="K,K,...",
                    help="also the cornering manoeuvre's RMS trackPos difference for JAX cars "
                    "with each understeer gradient (rad per m/s^2), e.g. 0,0.002,0.004,0.006,"
                    "0.008,0.012: how sim_track.car.UNDERSTEER was fitted")
    ap.add_argument("--rolling-grid", default="", metavar="C,C,...",
                    help="also constant pedals from the grid and coasting, for JAX cars with "
                    "each rolling resistance (in g), e.g. 0.0043,0.006,0.008,0.01,0.012,0.015:"
                    " how sim_track.car.ROLLING was fitted (about 4 min more)")
    ap.add_argument("--tyre-slip", action="store_true",
                    help="every JAX car of the run with the tyre slip (yaw lag, front-tyre "
                    "scrub, brake lock: sim_track.car.with_tyre_slip); writes "
                    "sim_vs_torcs_slip.json and its plots in sim_vs_torcs_slip/")
    ap.add_argument("--dynamic", action="store_true",
                    help="every JAX car of the run with the dynamic bicycle (axle tyre forces "
                    "from TORCS's magic formula, yaw inertia: sim_track.car.with_dynamics); "
                    "writes sim_vs_torcs_dynamic.json and its plots in sim_vs_torcs_dynamic/")
    args = ap.parse_args()
    if args.tyre_slip and args.dynamic:
        ap.error("--tyre-slip and --dynamic are two car models: choose one")
    CAR_OPTIONS.clear()
    CAR_OPTIONS.update({"tyre_slip": True} if args.tyre_slip else {},
                       **({"dynamic": True} if args.dynamic else {}))
    suffix = "_slip" if args.tyre_slip else "_dynamic" if args.dynamic else ""
    out_path = RESULTS.with_name(f"sim_vs_torcs{suffix}.json")
    grids = {}
    for flag in ("understeer_grid", "rolling_grid"):
        text = getattr(args, flag)
        try:
            grids[flag] = [float(k) for k in text.split(",") if k.strip()]
        except ValueError:
            ap.error(f"--{flag.replace('_', '-')}: a comma list of numbers, got {text!r}")
    grid = grids["understeer_grid"]
    t0 = time.time()
    metrics, traces = straight_line(args.quick)
    metrics += rpm_in_gears(args.quick)
    metrics += part_throttle(args.quick)
    metrics += gearbox_hysteresis(args.quick)
    weave, weave_traces = weaving(args.quick)
    metrics += weave
    traces.update(weave_traces)
    metrics += rolling_fit(grids["rolling_grid"])
    metrics += walls(args.quick)
    laps, lap_traces = scripted_laps(args.quick)
    metrics += laps
    traces.update(lap_traces)
    corner, corner_traces, corner_table = cornering(args.quick, grid)
    metrics += corner
    traces.update(corner_traces)
    agent, agent_traces = agent_closed_loop(args.quick)
    metrics += agent
    metrics += agent_transfer(args.quick)
    metrics += agent_transfer(args.quick, HYST_AGENT, HYST_AGENT_WHALE, HYSTERESIS_KMH)
    metrics += agent_transfer(args.quick, SLIP_AGENT, SLIP_AGENT_WHALE, HYSTERESIS_KMH,
                              "tyre_slip")
    metrics += agent_transfer(args.quick, DYN_AGENT, DYN_AGENT_WHALE, HYSTERESIS_KMH, "dynamic")
    traces.update(agent_traces)
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    plot_dir = RESULTS.parent / f"sim_vs_torcs{suffix}" if suffix else RESULTS.parent
    plot_dir.mkdir(parents=True, exist_ok=True)
    pngs = plots(traces, plot_dir)
    # the JAX car's speedY in scripted laps is reported above; its lap speed traces too
    res = {
        "benchmark": "sim_vs_torcs", "quick": args.quick,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "car": "car1-trb1 (Debian torcs-data 1.3.7) vs sim_track.car.default_car()"
               + (" with with_tyre_slip" if args.tyre_slip else "")
               + (" with with_dynamics" if args.dynamic else ""),
        "wall_s": round(time.time() - t0, 1),
        "metrics": metrics,
        "cornering_table": corner_table,
        "elsewhere": [
            {"name": "rank check: Spearman correlation of >= 6 hyperparameter sets' fitness "
                     "between backends", "where": "python -m benchmarks.rank_check "
                                                  "(benchmarks/results/rank_check.json)"},
        ],
        "plots": pngs,
    }
    out_path.write_text(json_text(res, indent=1))
    for m in metrics:
        rel = "-" if m["rel_error"] is None else f"{100 * m['rel_error']:.1f} %"
        print(f"{'ok ' if m['ok'] else 'NO ' if m['ok'] is False else '   '} {m['name']}: "
              f"TORCS {m['torcs']} JAX {m['jaxsim']} ({rel})")
    print(f"wrote {out_path} ({res['wall_s']} s)")


if __name__ == "__main__":
    main()
