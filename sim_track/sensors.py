"""Car localisation on the centreline and the SCR rangefinders, in JAX (one car; vmap it).

Localisation projects the car onto the sub-segments in a small window around its last
sub-segment (exact for lines and arcs). The rangefinders intersect each ray analytically with
the left and right edge primitives (lines and circular arcs) listed in the track's window
for the car's sub-segment and take the nearest hit, capped at the range.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim_track.tracks import Track

LOC_BACK = 2  # sub-segments searched behind the last known one
LOC_AHEAD = 5  # ... and ahead of it (the car moves < 2 m per 20 ms step)
_EPS = 1e-6


def wrap_angle(a: jax.Array) -> jax.Array:
    """Wrap an angle to [-pi, pi)."""
    return (a + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def _safe_k(k: jax.Array) -> jax.Array:
    return jnp.where(k == 0.0, 1.0, k)


def centreline_pose(track: Track, i: jax.Array, u: jax.Array) -> tuple[jax.Array, ...]:
    """Centreline point (x, y) and heading at distance ``u`` into sub-segment ``i``."""
    x0, y0, h0, k = track.x[i], track.y[i], track.heading[i], track.curvature[i]
    kk = _safe_k(k)
    h = h0 + k * u
    xa = x0 + (jnp.sin(h) - jnp.sin(h0)) / kk
    ya = y0 - (jnp.cos(h) - jnp.cos(h0)) / kk
    xs = x0 + u * jnp.cos(h0)
    ys = y0 + u * jnp.sin(h0)
    straight = k == 0.0
    return jnp.where(straight, xs, xa), jnp.where(straight, ys, ya), h


def project(track: Track, i: jax.Array, x: jax.Array, y: jax.Array) -> tuple[jax.Array, ...]:
    """Project (x, y) on sub-segment ``i``'s centreline: (u along it, d to the left)."""
    x0, y0, h0, k = track.x[i], track.y[i], track.heading[i], track.curvature[i]
    dx, dy = x - x0, y - y0
    c, s = jnp.cos(h0), jnp.sin(h0)
    u_line = dx * c + dy * s
    d_line = -dx * s + dy * c
    kk = _safe_k(k)
    rho = 1.0 / kk  # signed radius: centre at p0 + rho * n0
    cx, cy = x0 - rho * s, y0 + rho * c
    rx, ry = x - cx, y - cy
    ax, ay = x0 - cx, y0 - cy  # start radial vector
    cross = ax * ry - ay * rx
    dot = ax * rx + ay * ry
    phi = jnp.arctan2(jnp.sign(kk) * cross, dot)
    u_arc = phi * jnp.abs(rho)
    d_arc = jnp.sign(kk) * (jnp.abs(rho) - jnp.hypot(rx, ry))
    straight = k == 0.0
    return jnp.where(straight, u_line, u_arc), jnp.where(straight, d_line, d_arc)


def localise(track: Track, seg: jax.Array, x: jax.Array, y: jax.Array) -> tuple[jax.Array, ...]:
    """Find the sub-segment under (x, y) near ``seg``.

    Returns:
      (seg, u, d, s, heading): sub-segment index, distance into it, signed lateral offset
      (m, + left), arc length from the start line (m) and the track heading there (rad).
    """
    n = track.n_seg
    cand = (seg + jnp.arange(-LOC_BACK, LOC_AHEAD + 1)) % n
    u, d = project(track, cand, x, y)
    outside = jnp.maximum(jnp.maximum(-u, u - track.seg_len[cand]), 0.0)
    best = jnp.argmin(outside)
    i, ui, di = cand[best], u[best], d[best]
    ui = jnp.clip(ui, 0.0, track.seg_len[i])
    return i, ui, di, track.s[i] + ui, track.heading[i] + track.curvature[i] * ui


def _cross(ax: jax.Array, ay: jax.Array, bx: jax.Array, by: jax.Array) -> jax.Array:
    return ax * by - ay * bx


def _line_hits(track: Track, win: jax.Array, px: jax.Array, py: jax.Array,
               dx: jax.Array, dy: jax.Array) -> jax.Array:
    """Nearest ray distance to the line edges in ``win``; rays [R], edges [W, 2]."""
    a = track.line_a[win]  # [W, 2, 2]
    e = track.line_e[win]
    ax, ay = a[..., 0] - px, a[..., 1] - py  # [W, 2]
    ex, ey = e[..., 0], e[..., 1]
    dxr, dyr = dx[:, None, None], dy[:, None, None]  # [R, 1, 1]
    denom = _cross(dxr, dyr, ex, ey)
    ok = jnp.abs(denom) > _EPS
    inv = 1.0 / jnp.where(ok, denom, 1.0)
    t = _cross(ax, ay, ex, ey) * inv
    u = _cross(ax, ay, dxr, dyr) * inv
    hit = ok & (t > 0.0) & (u >= 0.0) & (u <= 1.0)
    return jnp.min(jnp.where(hit, t, jnp.inf), axis=(1, 2))


def _arc_hits(track: Track, win: jax.Array, px: jax.Array, py: jax.Array,
              dx: jax.Array, dy: jax.Array) -> jax.Array:
    """Nearest ray distance to the arc edges in ``win``; rays [R], edges [W, 2]."""
    c = track.arc_c[win]  # [W, 2, 2]
    r = track.arc_r[win]  # [W, 2]
    a = track.arc_a[win]
    b = track.arc_b[win]
    o = track.arc_o[win][:, None]  # [W, 1]
    ox, oy = px - c[..., 0], py - c[..., 1]  # car relative to centre [W, 2]
    dxr, dyr = dx[:, None, None], dy[:, None, None]
    bb = ox * dxr + oy * dyr  # [R, W, 2]
    q = (jnp.hypot(ox, oy) - r) * (jnp.hypot(ox, oy) + r)
    disc = bb * bb - q
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    best = jnp.inf
    for t in (-bb - sq, -bb + sq):
        hx, hy = ox + t * dxr, oy + t * dyr
        inside = ((o * _cross(a[..., 0], a[..., 1], hx, hy) >= 0.0)
                  & (o * _cross(hx, hy, b[..., 0], b[..., 1]) >= 0.0))
        hit = (disc >= 0.0) & (t > 0.0) & inside
        best = jnp.minimum(best, jnp.where(hit, t, jnp.inf))
    return jnp.min(best, axis=(1, 2))


def rangefinders(track: Track, seg: jax.Array, x: jax.Array, y: jax.Array, yaw: jax.Array,
                 angles: jax.Array, max_range: float = 200.0) -> jax.Array:
    """Distance (m) along each ray (car-relative ``angles``, rad, + left) to the road edge.

    Capped at ``max_range``. Valid for a car on the road; the env reports -1 off it.
    """
    ray = yaw + angles
    dx, dy = jnp.cos(ray), jnp.sin(ray)
    t_line = _line_hits(track, track.line_win[seg], x, y, dx, dy)
    t_arc = _arc_hits(track, track.arc_win[seg], x, y, dx, dy)
    return jnp.minimum(jnp.minimum(t_line, t_arc), max_range)
