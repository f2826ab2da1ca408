"""A scripted driver for tests and benchmarks: steer to the centreline, hold a target speed."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from sim_track import obs as obs_lib


def scripted_action(obs: jax.Array, vmax_kmh: float = 150.0, corner_ms: float = 9.0,
                    decel: float = 7.0) -> jax.Array:
    """(steer, accel, brake) from a 29-value observation.

    Steers like the gym_torcs sample driver (``angle * 10 / pi - 0.3 * trackPos``) and holds
    the speed from which it could brake to ``corner_ms`` before the edge the forward ray sees.
    """
    angle = obs[..., 0] * jnp.pi
    pos = obs[..., obs_lib.TRACK_POS.start]
    vx = obs[..., obs_lib.SPEED.start] * 300.0
    mid = obs_lib.TRACK.start + obs_lib.N_RANGEFINDERS // 2
    fwd = obs[..., mid] * obs_lib.RANGEFINDER_RANGE_M
    target = jnp.minimum(vmax_kmh / 3.6,
                         jnp.sqrt(corner_ms**2 + 2.0 * decel * jnp.maximum(fwd - 15.0, 0.0)))
    target = 3.6 * target
    steer = angle * 10.0 / jnp.pi - 0.3 * pos
    accel = jnp.where(vx < target, 1.0, 0.0)
    brake = jnp.where(vx > target + 5.0, 1.0, 0.0)
    return jnp.stack([steer, accel, brake], axis=-1)
