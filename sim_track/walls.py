"""TORCS's walls on the JAX car: a car that reaches a barrier slides along it.

TORCS (simuv2's ``SimCarCollideXYScene``) checks each corner of the car against the track's
outer edges, the walls at the outer edge of each side's border and side
(``Track.wall_left/right``, from the track XML: ``sim_track.trackfile``). A corner past a
wall moves the car back along the wall's normal and takes off part of the corner's
velocity into the wall: the barrier surface's friction share (0 for the barriers of Aalborg
and Alpine-1) and its rebound share (``WALL_REBOUND``: TORCS's default surface rebound,
which neither track's barriers override). Nothing slows the car along the wall, so a car
pressed against it keeps its speed (measured: car1-trb1 held 50 km/h along Aalborg's walls,
its trackPos within 0.01-0.02 of the reach computed here).

Here the car is a rectangle of car1-trb1's overall length and width
(``sim_track.car.BODY_LENGTH_M``, ``BODY_WIDTH_M``); at heading ``a`` to the track its
corners reach ``W/2 |cos a| + L/2 |sin a|`` across it. Past a wall, the car moves back to
touch it. The dynamic car (a velocity of its own across its heading) then has the
velocity's component into the wall scaled by ``1 - WALL_REBOUND``, as TORCS. The kinematic
cars move along their heading, so a car pressed to a wall at an angle would lose that share
of its speed at every step, which TORCS's car, sliding, does not: they keep their speed and
only move back (on Aalborg's walls, driven at 50 km/h pressed to the left wall, the
kinematic car held 47-50 km/h where TORCS's held 49-50, at the same trackPos within 0.02).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim_track.car import BODY_LENGTH_M, BODY_WIDTH_M, CarState
from sim_track.tracks import Track

WALL_REBOUND = 0.5  # tTrackSurface kRebound default (track4.cpp AddTrackSurface)


def walls_at(track: Track, seg: jax.Array, s: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Distances (m) from the centreline to the left and right walls at arc length ``s`` of
    sub-segment ``seg``."""
    frac = jnp.clip((s - track.s[seg]) / track.seg_len[seg], 0.0, 1.0)
    left = track.wall_left[seg, 0] + frac * (track.wall_left[seg, 1] - track.wall_left[seg, 0])
    right = track.wall_right[seg, 0] + frac * (track.wall_right[seg, 1]
                                               - track.wall_right[seg, 0])
    return left, right


def hold(car: CarState, d: jax.Array, heading: jax.Array, left: jax.Array, right: jax.Array,
         dynamic: bool) -> tuple[CarState, jax.Array]:
    """The car kept inside the walls (module docstring): (car, its new lateral offset).

    ``d``: the car's signed distance from the centreline (m, + left); ``heading``: the
    track's heading there; ``left``/``right``: the walls' distances (:func:`walls_at`);
    ``dynamic``: the car has a lateral velocity of its own (``CarParams.dynamic``).
    """
    a = car.yaw - heading
    ca, sa = jnp.cos(a), jnp.sin(a)
    reach = 0.5 * BODY_WIDTH_M * jnp.abs(ca) + 0.5 * BODY_LENGTH_M * jnp.abs(sa)
    hit_left = d + reach > left
    hit_right = d - reach < -right
    d_new = jnp.where(hit_left, left - reach, jnp.where(hit_right, reach - right, d))
    shift = d_new - d
    ch, sh = jnp.cos(heading), jnp.sin(heading)
    moved = car.replace(x=car.x - sh * shift, y=car.y + ch * shift)
    if not dynamic:
        return moved, d_new
    along = car.u * ca - car.v * sa  # velocity in the track's frame (+ left across)
    across = car.u * sa + car.v * ca
    into = (hit_left & (across > 0.0)) | (hit_right & (across < 0.0))
    across = jnp.where(into, (1.0 - WALL_REBOUND) * across, across)
    return moved.replace(u=along * ca + across * sa, v=-along * sa + across * ca), d_new


__all__ = ["WALL_REBOUND", "hold", "walls_at"]
