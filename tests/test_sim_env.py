"""The functional env: resets, termination rules, auto-reset, jit == no-jit, no re-tracing,
vmap over both tracks, and a scripted controller lapping Aalborg and Alpine-1."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import obs as obs_lib
from sim_track.env import SimTrackEnv, stack_params
from sim_track.scripted import scripted_action

ENV = SimTrackEnv()
PARAMS = {name: ENV.default_params(name, max_steps=20_000) for name in ("aalborg", "alpine-1")}
STEP = jax.jit(ENV.step)


LAP_STEPS = {"aalborg": 8000, "alpine-1": 16_500}  # scripted laps: 147 and 322 s


@functools.cache
def _lap(name):
    """A scripted-driver rollout of a bit more than one lap (shared by two tests)."""
    return jax.tree.map(np.asarray, _rollout(PARAMS[name], LAP_STEPS[name])[1])


def _rollout(params, n, seed=0, policy=scripted_action):
    def run(key):
        obs, st = ENV.reset(key, params)

        def body(c, k):
            obs, st = c
            out = ENV.step(k, st, policy(obs), params)
            return (out[0], out[1]), (out[2], out[3], out[4], out[5]["distance"],
                                      out[5]["terminal_obs"], st.car.x, st.car.y)

        return jax.lax.scan(body, (obs, st), jax.random.split(key, n))

    return jax.jit(run)(jax.random.key(seed))


def test_reset_is_on_the_start_line_at_rest():
    obs, st = ENV.reset(jax.random.key(3), PARAMS["aalborg"])
    assert obs.shape == (obs_lib.OBS_DIM,) and obs.dtype == jnp.float32
    assert float(st.s) == 0.0 and float(st.car.u) == 0.0
    assert abs(float(obs[obs_lib.TRACK_POS.start])) < 1e-6 and abs(float(obs[0])) < 1e-6
    np.testing.assert_array_equal(np.asarray(obs[obs_lib.SPEED]), 0.0)
    # at the start line of Aalborg the side rays see the 5 m half-widths
    assert float(obs[1]) * 200.0 == pytest.approx(5.0 * np.sqrt(2), abs=1e-3)


def test_random_starts_spread_over_the_track():
    params = ENV.default_params("alpine-1", random_start=True, n_starts=32)
    s = [float(ENV.reset(jax.random.key(i), params)[1].s) for i in range(40)]
    assert len(set(np.round(s, 3))) > 15
    assert max(s) > 3000.0
    obs, st = ENV.reset(jax.random.key(7), params)
    assert abs(float(obs[obs_lib.TRACK_POS.start])) < 1e-3 and float(st.car.u) == 0.0
    assert abs(float(obs[0])) < 1e-3


def test_flying_starts_roll_at_their_table_speed():
    from sim_track.gearbox import gear_for_float

    params = ENV.default_params("aalborg", random_start=True, n_starts=64,
                                start_speed_kmh=150.0)
    kmh = np.asarray(params.start_u) * 3.6
    assert kmh.min() >= 0.0 and kmh.max() <= 150.0 and kmh.max() > 140.0
    # neighbouring points get far-apart speeds (the golden-ratio sequence), not a ramp
    assert np.median(np.abs(np.diff(kmh))) > 30.0
    np.testing.assert_allclose(np.asarray(params.start_obs[:, 21]) * 300.0, kmh, rtol=1e-5)
    for i in range(8):
        obs, st = ENV.reset(jax.random.key(i), params)
        v = float(st.car.u) * 3.6
        assert float(obs[21]) * 300.0 == pytest.approx(v, rel=1e-5)
        assert int(st.car.gear) == gear_for_float(v) and float(st.car.shift) == 0.0
        if v > 20.0:  # rolling on: the next step (no pedals) keeps nearly all the speed
            nxt = STEP(jax.random.key(0), st, jnp.zeros(3), params)[1]
            assert 0.97 * v < float(nxt.car.u) * 3.6 < v
    # 0 (the default) keeps every start at rest, in first gear engaging
    rest = ENV.default_params("aalborg", random_start=True, n_starts=64)
    np.testing.assert_array_equal(np.asarray(rest.start_u), 0.0)
    st = ENV.reset(jax.random.key(1), rest)[1]
    assert float(st.car.u) == 0.0 and float(st.car.shift) > 0.0


@pytest.mark.parametrize("name", ["aalborg", "alpine-1"])
def test_scripted_controller_laps_the_track(name):
    params = PARAMS[name]
    rew, term, trunc, dist, tobs, x, y = _lap(name)
    assert not term.any(), f"left the road / stopped at step {np.argmax(term)}"
    assert dist.sum() > float(params.track.length)
    track_pos = np.asarray(tobs)[:, obs_lib.TRACK_POS.start]
    assert np.abs(track_pos).max() < 1.0
    assert np.asarray(rew).mean() > 0.0


def test_distance_raced_sums_to_the_lap_length():
    params = PARAMS["aalborg"]
    rew, term, trunc, dist, tobs, x, y = _lap("aalborg")
    # the lap is done when the car is back at the start line; sum to that crossing
    s_total = np.cumsum(dist)
    lap_idx = int(np.argmax(s_total >= float(params.track.length)))
    back = np.hypot(np.asarray(x)[lap_idx], np.asarray(y)[lap_idx])
    assert back < 3.0  # a lap of centreline distance brings it back to the start line
    assert np.all(dist > -1e-3) and dist.max() < 2.0


def test_jit_equals_no_jit():
    params = PARAMS["alpine-1"]
    obs, st = ENV.reset(jax.random.key(0), params)
    outs = []
    for jitted in (True, False):
        o, s = obs, st
        step = STEP if jitted else ENV.step
        traj = []
        for i in range(3):
            with jax.disable_jit(not jitted):
                o, s, r, te, tr, info = step(jax.random.key(i), s, scripted_action(o), params)
            traj.append(np.asarray(o))
        outs.append(np.stack(traj))
    np.testing.assert_allclose(outs[0], outs[1], rtol=1e-5, atol=1e-5)


def test_no_retrace_across_params_values():
    traces = []

    def counted(key, state, action, params):
        traces.append(1)
        return ENV.step(key, state, action, params)

    step = jax.jit(counted)
    p = PARAMS["aalborg"]
    obs, st = ENV.reset(jax.random.key(0), p)
    for i, p2 in enumerate([p, p.replace(max_steps=jnp.int32(7)),
                            p.replace(car=p.car.replace(mu=jnp.float32(0.9))),
                            p.replace(min_progress_kmh=jnp.float32(2.0))]):
        out = step(jax.random.key(i), st, jnp.array([0.0, 1.0, 0.0]), p2)
        st = out[1]
    assert len(traces) == 1


def test_vmap_over_both_tracks_matches_single_runs():
    both = stack_params([PARAMS["aalborg"], PARAMS["alpine-1"]])
    keys = jax.random.split(jax.random.key(1), 2)
    reset = jax.vmap(ENV.reset)
    step = jax.jit(jax.vmap(ENV.step))
    obs, st = reset(keys, both)
    singles = [ENV.reset(keys[i], PARAMS[n]) for i, n in enumerate(("aalborg", "alpine-1"))]
    for i in range(2):
        np.testing.assert_allclose(np.asarray(obs[i]), np.asarray(singles[i][0]), atol=1e-6)
    solo = [list(s) for s in singles]
    for t in range(10):
        k = jax.random.split(jax.random.key(100 + t), 2)
        obs, st, r, te, tr, info = step(k, st, scripted_action(obs), both)
        for i, n in enumerate(("aalborg", "alpine-1")):
            o1, s1 = solo[i]
            o1, s1, *_ = STEP(k[i], s1, scripted_action(o1), PARAMS[n])
            solo[i] = [o1, s1]
    for i in range(2):
        np.testing.assert_allclose(np.asarray(obs[i]), np.asarray(solo[i][0]), atol=1e-5)
    # different tracks, different views: Alpine-1 is 12 m wide, Aalborg 10 m
    assert not np.allclose(np.asarray(obs[0]), np.asarray(obs[1]))


def test_truncation_and_auto_reset():
    # 10 steps: the first 0.15 s engage first gear (no drive, as TORCS out of neutral)
    params = ENV.default_params("aalborg", max_steps=10)
    obs, st = ENV.reset(jax.random.key(0), params)
    for i in range(10):
        obs, st, r, te, tr, info = STEP(jax.random.key(i), st, jnp.array([0.0, 1.0, 0.0]),
                                        params)
    assert bool(tr) and not bool(te)
    assert int(st.t) == 0 and float(st.car.u) == 0.0  # auto-reset
    assert float(info["terminal_obs"][obs_lib.SPEED.start]) > 0.0  # pre-reset observation
    assert float(obs[obs_lib.SPEED.start]) == 0.0
    assert float(info["distance_raced"]) > 0.0


def test_no_progress_terminates():
    params = ENV.default_params("aalborg", no_progress_steps=30)
    obs, st = ENV.reset(jax.random.key(0), params)
    for i in range(30):
        obs, st, r, te, tr, info = STEP(jax.random.key(i), st, jnp.zeros(3), params)
        assert bool(te) == (i == 29)
    assert bool(info["no_progress"]) and not bool(info["off_track"])
    off = ENV.default_params("aalborg", no_progress_steps=0)  # disabled
    obs, st = ENV.reset(jax.random.key(0), off)
    for i in range(40):
        obs, st, r, te, tr, info = STEP(jax.random.key(i), st, jnp.zeros(3), off)
        assert not bool(te)


def test_facing_backwards_terminates():
    params = PARAMS["aalborg"]
    obs, st = ENV.reset(jax.random.key(0), params)
    st = st.replace(car=st.car.replace(yaw=jnp.float32(np.pi), u=jnp.float32(5.0)))
    obs, st, r, te, tr, info = STEP(jax.random.key(1), st, jnp.zeros(3), params)
    assert bool(te) and bool(info["backwards"]) and not bool(info["off_track"])
    assert abs(float(info["terminal_obs"][0])) > 0.9  # angle ~ pi


def test_reward_is_eq15():
    params = PARAMS["aalborg"]
    obs, st = ENV.reset(jax.random.key(0), params)
    for i in range(50):
        obs, st, r, te, tr, info = STEP(jax.random.key(i), st, jnp.array([0.05, 1.0, 0.0]),
                                        params)
    o = info["terminal_obs"]
    vx, ang, pos = o[21] * 300.0, o[0] * np.pi, o[20]
    expected = vx * np.cos(ang) - abs(vx * np.sin(ang)) - vx * abs(pos)
    assert float(r) == pytest.approx(float(expected), rel=1e-4)
    assert abs(float(o[22])) > 0.0 or abs(float(o[0])) > 0.0


def test_bad_params_are_errors():
    with pytest.raises(ValueError, match="rangefinder_angles_deg"):
        ENV.default_params("aalborg", rangefinder_angles_deg=[0.0, 120.0])
    with pytest.raises(ValueError, match="n_starts"):
        ENV.default_params("aalborg", n_starts=0)
    with pytest.raises(ValueError, match="start_speed_kmh.*0.*300"):
        ENV.default_params("aalborg", start_speed_kmh=-5.0)
