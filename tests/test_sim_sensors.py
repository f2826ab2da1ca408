"""Sensors: known poses, SCR sign conventions, off-track readings, and a brute-force check."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import obs as obs_lib
from sim_track.car import car_at_rest, default_car
from sim_track.env import SimTrackEnv, read_sensors
from sim_track.render import track_outline
from sim_track.sensors import centreline_pose, localise, rangefinders
from sim_track.tracks import load_track

AALBORG = load_track("aalborg")
DEG = np.pi / 180.0
# Aalborg opens with 120 + 59.94125 m of straight, then a right turn of radius 12.192 m.
STRAIGHT = 120.0 + 59.94125
R_FIRST = 12.192


@jax.jit
def _read_at(track, s, d, dyaw, angles):
    seg = jnp.clip(jnp.searchsorted(track.s, s, side="right") - 1, 0, track.n_seg - 1)
    x, y, h = centreline_pose(track, seg, s - track.s[seg])
    x, y = x - d * jnp.sin(h), y + d * jnp.cos(h)
    car = car_at_rest(x, y, h + dyaw, default_car())
    return read_sensors(track, car, seg, angles)


def _read(track, s, d, dyaw=0.0, angles_deg=obs_lib.DEFAULT_RANGEFINDER_ANGLES_DEG):
    """SCR readings of a car at arc length s, d m left of the centreline, yawed by dyaw."""
    f = lambda v: jnp.float32(v)  # noqa: E731
    return _read_at(track, f(s), f(d), f(dyaw),
                    jnp.asarray(np.radians(angles_deg), jnp.float32))


def test_side_and_forward_rays_on_the_start_straight():
    sn = _read(AALBORG, 10.0, 2.0, angles_deg=[-90.0, -45.0, 0.0, 45.0, 90.0])
    right, right45, fwd, left45, left = np.asarray(sn.track)
    assert left == pytest.approx(3.0, abs=1e-3)  # half-width 5 m, car 2 m left of centre
    assert right == pytest.approx(7.0, abs=1e-3)
    assert left45 == pytest.approx(3.0 * np.sqrt(2), abs=1e-3)
    assert right45 == pytest.approx(7.0 * np.sqrt(2), abs=1e-3)
    # the forward ray (y = 2) meets the outer edge of the right turn, centre (STRAIGHT, -R)
    outer = R_FIRST + 5.0
    expected = STRAIGHT + np.sqrt(outer**2 - (R_FIRST + 2.0) ** 2) - 10.0
    assert fwd == pytest.approx(expected, abs=0.02)


def test_default_forward_ray_sees_the_next_bend():
    sn = _read(AALBORG, 10.0, 2.0)
    rays = np.asarray(sn.track)
    assert rays.shape == (19,)
    outer = R_FIRST + 5.0
    assert rays[9] == pytest.approx(STRAIGHT + np.sqrt(outer**2 - 14.192**2) - 10.0, abs=0.02)
    assert np.all(rays[:9] <= 200.0) and np.all(rays > 0.0)


def test_range_cap():
    # Alpine-1 far down a long straight would exceed 200 m; everything is capped
    tr = load_track("alpine-1")
    for s in np.linspace(0.0, 6000.0, 25):
        rays = np.asarray(_read(tr, float(s), 0.0).track)
        assert rays.max() <= 200.0 and rays.min() > 0.0


def test_scr_sign_conventions():
    left = _read(AALBORG, 30.0, 2.5)
    right = _read(AALBORG, 30.0, -2.5)
    assert float(left.track_pos) == pytest.approx(0.5, abs=1e-4)  # +1 is the left edge
    assert float(right.track_pos) == pytest.approx(-0.5, abs=1e-4)
    yawed_left = _read(AALBORG, 30.0, 0.0, dyaw=0.1)
    # SCR: angle = track direction - car yaw
    assert float(yawed_left.angle) == pytest.approx(-0.1, abs=1e-5)
    rays = np.asarray(yawed_left.track)
    assert rays[-1] < rays[0]  # the +45 deg ray now points more at the left edge


def test_every_ray_reads_minus_one_off_track():
    sn = _read(AALBORG, 30.0, 5.5)
    assert float(sn.track_pos) > 1.0
    np.testing.assert_array_equal(np.asarray(sn.track), -1.0)


def test_leaving_the_road_terminates():
    env = SimTrackEnv()
    params = env.default_params("aalborg")
    step = jax.jit(env.step)
    obs, st = env.reset(jax.random.key(0), params)
    for i in range(400):
        obs, st, r, term, trunc, info = step(jax.random.key(i), st,
                                             jnp.array([0.3, 1.0, 0.0]), params)
        if bool(term):
            break
    assert bool(term) and bool(info["off_track"])
    assert float(info["terminal_obs"][obs_lib.TRACK_POS.start]) > 1.0
    np.testing.assert_allclose(np.asarray(info["terminal_obs"][obs_lib.TRACK]), -0.005)
    assert float(obs[obs_lib.TRACK_POS.start]) == 0.0  # auto-reset to the start line


_localise = jax.jit(localise)


def test_localise_recovers_s_and_offset():
    tr = load_track("alpine-1")
    rng = np.random.default_rng(0)
    for s in rng.uniform(0.0, float(tr.length), 20):
        d = rng.uniform(-5.0, 5.0)
        sn = _read(tr, float(s), d)
        assert float(sn.s) == pytest.approx(s, abs=0.01)
        assert float(sn.track_pos) * 6.0 == pytest.approx(d, abs=0.01)
        seg = _localise(tr, sn.seg, *centreline_pose(tr, sn.seg, 0.0)[:2])[0]
        assert int(seg) in (int(sn.seg), int(sn.seg) - 1)


def _brute_force(track, x, y, yaw, angles):
    """First crossing of each ray with densely sampled edge polylines of the whole track."""
    _, left, right = track_outline(track, per_segment=24)
    a = np.concatenate([left[:-1], right[:-1]])
    e = np.concatenate([left[1:] - left[:-1], right[1:] - right[:-1]])
    out = []
    for ang in angles:
        d = np.array([np.cos(yaw + ang), np.sin(yaw + ang)])
        ap = a - np.array([x, y])
        den = d[0] * e[:, 1] - d[1] * e[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (ap[:, 0] * e[:, 1] - ap[:, 1] * e[:, 0]) / den
            u = (ap[:, 0] * d[1] - ap[:, 1] * d[0]) / den
        ok = (t > 0) & (u >= 0) & (u <= 1)
        out.append(min(t[ok].min() if ok.any() else np.inf, 200.0))
    return np.array(out)


_rays = jax.jit(rangefinders)


@pytest.mark.parametrize("name", ["aalborg", "alpine-1"])
def test_rays_match_a_brute_force_reference(name):
    tr = load_track(name)
    rng = np.random.default_rng(1)
    angles = np.radians(np.asarray(obs_lib.DEFAULT_RANGEFINDER_ANGLES_DEG))
    errs = []
    for s in rng.uniform(0.0, float(tr.length), 40):
        hw = float(tr.half_width_left[0])
        sn = _read(tr, float(s), rng.uniform(-0.8, 0.8) * hw, dyaw=rng.normal(0.0, 0.15))
        seg = int(sn.seg)
        x0, y0, h0 = centreline_pose(tr, jnp.int32(seg), sn.s - tr.s[seg])
        d = float(sn.track_pos) * hw
        x, y = float(x0) - d * np.sin(float(h0)), float(y0) + d * np.cos(float(h0))
        yaw = float(h0) - float(sn.angle)
        ours = np.asarray(_rays(tr, jnp.int32(seg), jnp.float32(x), jnp.float32(y),
                                       jnp.float32(yaw), jnp.asarray(angles, jnp.float32)))
        errs.append(np.abs(ours - _brute_force(tr, x, y, yaw, angles)))
    errs = np.concatenate(errs)
    assert np.median(errs) < 0.01
    assert np.quantile(errs, 0.98) < 0.25
    assert np.mean(errs > 2.0) < 0.01  # grazing rays may pass just inside/outside an edge
