"""TORCS's walls on the JAX car: a car that reaches a barrier slides along it, or sticks.

TORCS (simuv2's ``SimCarCollideXYScene``) checks each corner of the car against the track's
outer edges, the walls at the outer edge of each side's border and side
(``Track.wall_left/right``, from the track XML: ``sim_track.trackfile``). A corner past a
wall moves the car back along the wall's normal and takes off part of the corner's
velocity into the wall: the barrier surface's friction share (0 for the barriers of Aalborg
and Alpine-1) and its rebound share (``WALL_REBOUND``: TORCS's default surface rebound,
which neither track's barriers override). The wall itself takes no speed along it: pressed
gently to Aalborg's walls car1-trb1 held 50 km/h, its trackPos within 0.01-0.02 of the
reach computed here; what stops it where a wall closes across its path is its tyres.

Here the car is a rectangle of car1-trb1's overall length and width
(``sim_track.car.BODY_LENGTH_M``, ``BODY_WIDTH_M``); at heading ``a`` to the track its
corners reach ``W/2 |cos a| + L/2 |sin a|`` across it. Past a wall, the car moves back to
touch it. The dynamic car (a velocity of its own across its heading) then has the
velocity's component into the wall scaled by ``1 - WALL_REBOUND``, as TORCS. The kinematic
cars move along their heading, so TORCS's rule would take that share of their speed at
every step, where TORCS's car slides along the wall with its tyres at a slip angle: what
slows it is their sideways force, whose share along the wall is a drag. So a kinematic car
pointing into the wall at ``a_w`` to it (the wall's own direction: it narrows or widens the
side) slows by ``mu g MF(|sin a_w|) |sin a_w|`` (``mu``: the car's road grip; ``MF``:
TORCS's magic formula, ``sim_track.car.magic_formula``). Pressed gently it keeps most of
its speed (along Aalborg's right wall at 50 km/h: 41 km/h median, TORCS's 50); driven
into a wall that closes across its path it stops, as TORCS's car does: an untrained
agent's exploration (steer 0.3 N, accel 0.5 + 0.1 N) on Aalborg under the reference rules
stays stuck at the first hairpin's wall for 94 % of 20,000 steps in both backends.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from sim_track.car import BODY_LENGTH_M, BODY_WIDTH_M, CarParams, CarState, G, magic_formula
from sim_track.tracks import Track

WALL_REBOUND = 0.5  # tTrackSurface kRebound default (track4.cpp AddTrackSurface)


class Walls(NamedTuple):
    """The walls beside a point of the track: distances (m) from the centreline, and each
    wall's direction relative to the track's (rad, + left)."""

    left: jax.Array
    right: jax.Array
    left_dir: jax.Array
    right_dir: jax.Array


def walls_at(track: Track, seg: jax.Array, s: jax.Array) -> Walls:
    """The walls at arc length ``s`` of sub-segment ``seg``."""
    frac = jnp.clip((s - track.s[seg]) / track.seg_len[seg], 0.0, 1.0)
    dl = track.wall_left[seg, 1] - track.wall_left[seg, 0]
    dr = track.wall_right[seg, 1] - track.wall_right[seg, 0]
    return Walls(left=track.wall_left[seg, 0] + frac * dl,
                 right=track.wall_right[seg, 0] + frac * dr,
                 left_dir=jnp.arctan(dl / track.seg_len[seg]),
                 right_dir=-jnp.arctan(dr / track.seg_len[seg]))


def hold(car: CarState, d: jax.Array, heading: jax.Array, walls: Walls, params: CarParams,
         dt: jax.Array) -> tuple[CarState, jax.Array]:
    """The car kept inside the walls (module docstring): (car, its new lateral offset).

    ``d``: the car's signed distance from the centreline (m, + left); ``heading``: the
    track's heading there; ``walls``: :func:`walls_at` there; ``params``: the car's (its
    road grip, tyre and whether it is the dynamic car); ``dt``: the step (s).
    """
    a = car.yaw - heading
    ca, sa = jnp.cos(a), jnp.sin(a)
    reach = 0.5 * BODY_WIDTH_M * jnp.abs(ca) + 0.5 * BODY_LENGTH_M * jnp.abs(sa)
    hit_left = d + reach > walls.left
    hit_right = d - reach < -walls.right
    d_new = jnp.where(hit_left, walls.left - reach,
                      jnp.where(hit_right, reach - walls.right, d))
    shift = d_new - d
    ch, sh = jnp.cos(heading), jnp.sin(heading)
    moved = car.replace(x=car.x - sh * shift, y=car.y + ch * shift)
    if not params.dynamic:
        a_wall = jnp.where(hit_left, a - walls.left_dir, walls.right_dir - a)  # + into it
        s_w = jnp.sin(jnp.clip(a_wall, 0.0, 0.5 * jnp.pi))
        scrub = params.mu * G * magic_formula(s_w, params) * s_w
        u = jnp.where(hit_left | hit_right, jnp.maximum(car.u - dt * scrub, 0.0), car.u)
        return moved.replace(u=u), d_new
    along = car.u * ca - car.v * sa  # velocity in the track's frame (+ left across)
    across = car.u * sa + car.v * ca
    into = (hit_left & (across > 0.0)) | (hit_right & (across < 0.0))
    across = jnp.where(into, (1.0 - WALL_REBOUND) * across, across)
    return moved.replace(u=along * ca + across * sa, v=-along * sa + across * ca), d_new


__all__ = ["WALL_REBOUND", "Walls", "hold", "walls_at"]
