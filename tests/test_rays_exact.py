"""Rangefinders against an exact float64 cast on TORCS's own sub-segment edges.

Each sub-segment's left and right edge is the centreline offset by the half-width: a line
segment on a straight, a circular arc on a curve. The reference casts every ray against
every sub-segment edge of the track in NumPy float64 (first hit, capped at 200 m) at random
on-road poses, and the JAX rangefinders (float32, fitted edge primitives) must agree.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import obs as obs_lib
from sim_track.sensors import localise, rangefinders
from sim_track.tracks import track_from_subsegments, track_subsegments

RANGE = obs_lib.RANGEFINDER_RANGE_M
ANGLES = np.radians(np.asarray(obs_lib.DEFAULT_RANGEFINDER_ANGLES_DEG))


def centreline(sub, s):
    """Centreline (x, y, heading) and sub-segment index at arc lengths ``s`` (float64)."""
    i = np.clip(np.searchsorted(sub.s, s, side="right") - 1, 0, sub.n - 1)
    u = s - sub.s[i]
    x0, y0, h0, k = sub.x[i], sub.y[i], sub.heading[i], sub.curvature[i]
    h = h0 + k * u
    kk = np.where(k == 0.0, 1.0, k)
    x = np.where(k == 0.0, x0 + u * np.cos(h0), x0 + (np.sin(h) - np.sin(h0)) / kk)
    y = np.where(k == 0.0, y0 + u * np.sin(h0), y0 - (np.cos(h) - np.cos(h0)) / kk)
    return x, y, h, i


def exact_rays(sub, x, y, yaw, angles=ANGLES, max_range=RANGE):
    """Distance along each ray from (x, y) to the first sub-segment edge (float64).

    Straight edges: segment p0 + off n0 + u L t0, u in [0, 1]. Curved edges: the arc
    c - (rho - off) n(h), h from h0 to h0 + k L, with rho = 1 / k and c = p0 + rho n0.
    """
    d = np.stack([np.cos(yaw + angles), np.sin(yaw + angles)], 1)[:, None, :]  # [R, 1, 2]
    hw = sub.width / 2.0
    best = np.full(len(angles), np.inf)
    for off in (hw, -hw):
        n0 = np.stack([-np.sin(sub.heading), np.cos(sub.heading)], 1)
        p0 = np.stack([sub.x, sub.y], 1)
        k = sub.curvature
        line = k == 0.0
        # lines
        a = (p0 + off * n0)[line] - (x, y)
        t0 = np.stack([np.cos(sub.heading), np.sin(sub.heading)], 1)[line]
        e = t0 * sub.length[line, None]
        den = d[..., 0] * e[:, 1] - d[..., 1] * e[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (a[:, 0] * e[:, 1] - a[:, 1] * e[:, 0]) / den
            u = (a[:, 0] * d[..., 1] - a[:, 1] * d[..., 0]) / den
        ok = (t > 0.0) & (u >= 0.0) & (u <= 1.0)
        best = np.minimum(best, np.where(ok, t, np.inf).min(1))
        # arcs
        kc = k[~line]
        rho = 1.0 / kc
        c = p0[~line] + rho[:, None] * n0[~line]
        r = np.abs(rho - off)
        o = np.array([x, y]) - c  # car relative to the centre
        b = o[:, 0] * d[..., 0] + o[:, 1] * d[..., 1]  # [R, E]
        disc = b * b - (o[:, 0] ** 2 + o[:, 1] ** 2 - r * r)
        sq = np.sqrt(np.maximum(disc, 0.0))
        h0 = sub.heading[~line]
        sweep = np.abs(kc) * sub.length[~line]
        for t in (-b - sq, -b + sq):
            q = o + t[..., None] * d  # hit point relative to the centre
            # -(rho - off) n(h) = q  =>  sin h = q_x / (rho - off), cos h = -q_y / (rho - off)
            h = np.arctan2(q[..., 0] / (rho - off), -q[..., 1] / (rho - off))
            turned = np.mod(np.sign(kc) * (h - h0), 2.0 * np.pi)
            ok = (disc >= 0.0) & (t > 0.0) & (turned <= sweep)
            best = np.minimum(best, np.where(ok, t, np.inf).min(1))
    return np.minimum(best, max_range)


def random_poses(sub, n, seed, max_pos=0.8, max_yaw=0.15):
    """``n`` on-road poses: uniform arc length, |trackPos| <= max_pos, yaw within max_yaw of
    the track heading. Returns float32-rounded (x, y, yaw) and the sub-segment index."""
    rng = np.random.default_rng(seed)
    s = rng.uniform(0.0, sub.total_length, n)
    x, y, h, i = centreline(sub, s)
    d = rng.uniform(-max_pos, max_pos, n) * sub.width / 2.0
    yaw = h + rng.uniform(-max_yaw, max_yaw, n)
    x, y = x - d * np.sin(h), y + d * np.cos(h)
    f32 = lambda a: a.astype(np.float32).astype(np.float64)  # noqa: E731
    return f32(x), f32(y), f32(yaw), i


@jax.jit
def _jax_rays(track, seg, x, y, yaw, angles):
    def one(seg, x, y, yaw):
        seg = localise(track, seg, x, y)[0]
        return rangefinders(track, seg, x, y, yaw, angles, RANGE)
    return jax.vmap(one)(seg, x, y, yaw)


def ray_errors(name, n=400, seed=0):
    """|JAX - exact| for every ray at ``n`` random on-road poses: [n, 19]."""
    sub = track_subsegments(name)
    track = track_from_subsegments(sub)
    x, y, yaw, i = random_poses(sub, n, seed)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    ours = np.asarray(_jax_rays(track, jnp.asarray(i, jnp.int32), f32(x), f32(y), f32(yaw),
                                f32(ANGLES)), np.float64)
    ref = np.stack([exact_rays(sub, x[j], y[j], yaw[j]) for j in range(n)])
    return np.abs(ours - ref)


def test_exact_cast_on_a_known_pose():
    # Aalborg's start straight: half-width 5 m, 120 + 59.94 m to a right turn of R 12.192 m
    sub = track_subsegments("aalborg")
    rays = exact_rays(sub, 10.0, 2.0, 0.0, np.radians([-90.0, 0.0, 45.0, 90.0]))
    straight, r = 120.0 + 59.94125, 12.192
    fwd = straight + np.sqrt((r + 5.0) ** 2 - (r + 2.0) ** 2) - 10.0
    np.testing.assert_allclose(rays, [7.0, fwd, 3.0 * np.sqrt(2.0), 3.0], atol=1e-6)


@pytest.mark.parametrize("name", ["aalborg", "alpine-1"])
def test_rays_match_an_exact_cast(name):
    errs = ray_errors(name, n=400, seed=0)
    assert np.mean(errs > 0.1) <= 0.001, (np.mean(errs > 0.1), np.quantile(errs, 0.99))
    assert np.median(errs) < 1e-3
