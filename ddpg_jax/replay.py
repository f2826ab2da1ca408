"""A ring replay buffer for one whale (vmap it for a population)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    """Transitions (s, a, r, s', terminated); ``ptr`` next write slot, ``size`` filled."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    ptr: jax.Array
    size: jax.Array


@struct.dataclass
class Batch:
    """A padded minibatch of max_batch_size transitions."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


def buffer_init(capacity: int, obs_dim: int, action_dim: int) -> Buffer:
    """An empty buffer."""
    z = lambda *s: jnp.zeros((capacity, *s), jnp.float32)  # noqa: E731
    return Buffer(z(obs_dim), z(action_dim), z(), z(obs_dim), z(),
                  jnp.int32(0), jnp.int32(0))


def buffer_add(buf: Buffer, obs: jax.Array, action: jax.Array, reward: jax.Array,
               next_obs: jax.Array, terminated: jax.Array, valid: jax.Array) -> Buffer:
    """Write one transition at ptr if ``valid`` (else leave the buffer unchanged)."""
    i = buf.ptr
    cap = buf.reward.shape[0]

    def put(arr: jax.Array, x: jax.Array) -> jax.Array:
        return arr.at[i].set(jnp.where(valid, x, arr[i]))

    return Buffer(put(buf.obs, obs), put(buf.action, action), put(buf.reward, reward),
                  put(buf.next_obs, next_obs), put(buf.terminated, terminated.astype(jnp.float32)),
                  jnp.where(valid, (i + 1) % cap, i),
                  jnp.where(valid, jnp.minimum(buf.size + 1, cap), buf.size))


def buffer_sample(key: jax.Array, buf: Buffer, max_batch: int, n: int | None = None) -> Batch:
    """max_batch transitions uniformly with replacement from the filled part.

    ``n``: keep only the first n of those max_batch draws (the same indices whatever n).
    """
    idx = jax.random.randint(key, (max_batch,), 0, jnp.maximum(buf.size, 1))
    if n is not None:
        idx = idx[:n]
    return Batch(buf.obs[idx], buf.action[idx], buf.reward[idx], buf.next_obs[idx],
                 buf.terminated[idx])
