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
    """Find the sub-segment under (x, y) among ``seg + track.loc_offsets``.

    Returns:
      (seg, u, d, s, heading): sub-segment index, distance into it, signed lateral offset
      (m, + left), arc length from the start line (m) and the track heading there (rad).
    """
    n = track.n_seg
    cand = (seg + track.loc_offsets) % n
    u, d = project(track, cand, x, y)
    outside = jnp.maximum(jnp.maximum(-u, u - track.seg_len[cand]), 0.0)
    best = jnp.argmin(outside)
    i, ui, di = cand[best], u[best], d[best]
    ui = jnp.clip(ui, 0.0, track.seg_len[i])
    return i, ui, di, track.s[i] + ui, track.heading[i] + track.curvature[i] * ui


def _line_terms(track: Track, win: jax.Array, px: jax.Array, py: jax.Array) -> jax.Array:
    """Per-edge terms of the line edges in ``win``: [5, E] (a - p, e, cross(a - p, e))."""
    a = track.line_a[win].reshape(-1, 2)  # [E, 2]: both sides of each primitive
    e = track.line_e[win].reshape(-1, 2)
    ax, ay = a[:, 0] - px, a[:, 1] - py
    ex, ey = e[:, 0], e[:, 1]
    return jnp.stack([ax, ay, ex, ey, ax * ey - ay * ex])


def _line_hits(terms: jax.Array, dx: jax.Array, dy: jax.Array) -> jax.Array:
    """Nearest distance along each ray [R] to the line edges (inf if none).

    Ray p + t d meets edge a + u e at t = cross(a - p, e) / cross(d, e) and
    u = cross(a - p, d) / cross(d, e), a hit when t > 0 and 0 <= u <= 1.
    """
    ax, ay, ex, ey, num_t = terms
    dxr, dyr = dx[:, None], dy[:, None]  # [R, 1]
    denom = dxr * ey - dyr * ex  # [R, E]
    num_u = ax * dyr - ay * dxr
    sg = jnp.sign(denom)
    hit = (num_t * sg > 0.0) & (num_u * sg >= 0.0) & (num_u * sg <= jnp.abs(denom))
    return jnp.min(jnp.where(hit, num_t / jnp.where(hit, denom, 1.0), jnp.inf), axis=1)


def _arc_terms(track: Track, win: jax.Array, px: jax.Array, py: jax.Array) -> jax.Array:
    """Per-edge terms of the arc edges in ``win``: [6, E]."""
    c = track.arc_c[win].reshape(-1, 2)  # [E, 2]
    r = track.arc_r[win].reshape(-1)
    va = track.arc_a[win].reshape(-1, 2)
    vb = track.arc_b[win].reshape(-1, 2)
    o = jnp.repeat(track.arc_o[win], 2)
    ox, oy = px - c[:, 0], py - c[:, 1]  # car relative to the centre
    on = jnp.hypot(ox, oy)
    q = (on - r) * (on + r)  # |p - c|^2 - r^2
    # chord B -> A (A -> B when clockwise): the arc lies on its left, the centre on its right
    kx, ky = o * (va[:, 0] - vb[:, 0]), o * (va[:, 1] - vb[:, 1])
    side0 = kx * (oy - va[:, 1]) - ky * (ox - va[:, 0])  # cross(k, p - c - A)
    return jnp.stack([ox, oy, q, kx, ky, side0])


def _arc_hits(terms: jax.Array, dx: jax.Array, dy: jax.Array) -> jax.Array:
    """Nearest distance along each ray [R] to the arc edges (inf if none).

    Ray p + t d meets the circle |x - c| = r at t = -b +/- sqrt(b^2 - q), b = (p - c).d,
    q = |p - c|^2 - r^2. A root is on the arc when it lies on the arc's side of the chord
    from the start to the end point (exact, as no arc turns more than 90 degrees).
    """
    ox, oy, q, kx, ky, side0 = terms
    dxr, dyr = dx[:, None], dy[:, None]  # [R, 1]
    b = ox * dxr + oy * dyr  # [R, E]
    dside = kx * dyr - ky * dxr  # cross(k, d)
    disc = b * b - q
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    near, far = -b - sq, -b + sq
    ok_near = (near > 0.0) & (side0 + near * dside >= 0.0)
    ok_far = (far > 0.0) & (side0 + far * dside >= 0.0)
    t = jnp.where(ok_near, near, jnp.where(ok_far, far, jnp.inf))
    return jnp.min(jnp.where(disc >= 0.0, t, jnp.inf), axis=1)


def rangefinders(track: Track, seg: jax.Array, x: jax.Array, y: jax.Array, yaw: jax.Array,
                 angles: jax.Array, max_range: float = 200.0) -> jax.Array:
    """Distance (m) along each ray (car-relative ``angles``, rad, + left) to the road edge.

    Capped at ``max_range``. Valid for a car on the road; the env reports -1 off it.
    """
    # the rays as rotations of their car-frame directions: one sine and cosine per car, not
    # per ray (cos(yaw + a) = cos yaw cos a - sin yaw sin a; cos a and sin a are shared)
    c, s, ca, sa = jnp.cos(yaw), jnp.sin(yaw), jnp.cos(angles), jnp.sin(angles)
    dx, dy = c * ca - s * sa, s * ca + c * sa
    lines = _line_terms(track, track.line_win[seg], x, y)
    arcs = _arc_terms(track, track.arc_win[seg], x, y)
    # Materialise the gathered per-edge terms once: without the barrier XLA fuses the
    # gathers into the [rays, edges] loops and redoes them for every ray (about 1.6x slower).
    lines, arcs, dx, dy = jax.lax.optimization_barrier((lines, arcs, dx, dy))
    t_line = _line_hits(lines, dx, dy)
    t_arc = _arc_hits(arcs, dx, dy)
    return jnp.minimum(jnp.minimum(t_line, t_arc), max_range)
