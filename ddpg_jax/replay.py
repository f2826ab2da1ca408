"""A ring replay buffer for one whale (vmap it for a population)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Buffer:
    """Transitions (s, a, r, s', terminated, ended); ``ptr`` next write slot, ``size`` filled.

    ``ended``: the episode ended after this transition (terminated or truncated), the
    boundary n-step returns stop at.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    ended: jax.Array
    ptr: jax.Array
    size: jax.Array


@struct.dataclass
class Batch:
    """A padded minibatch of max_batch_size transitions.

    ``discount``: None for one-step transitions (the TD target uses the whale's gamma), else
    each sample's bootstrap factor gamma^m after its m summed rewards (``buffer_sample_nstep``).
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    discount: jax.Array | None = None


def buffer_init(capacity: int, obs_dim: int, action_dim: int) -> Buffer:
    """An empty buffer."""
    z = lambda *s: jnp.zeros((capacity, *s), jnp.float32)  # noqa: E731
    return Buffer(z(obs_dim), z(action_dim), z(), z(obs_dim), z(), z(),
                  jnp.int32(0), jnp.int32(0))


def buffer_add(buf: Buffer, obs: jax.Array, action: jax.Array, reward: jax.Array,
               next_obs: jax.Array, terminated: jax.Array, valid: jax.Array,
               ended: jax.Array | None = None) -> Buffer:
    """Write one transition at ptr if ``valid`` (else leave the buffer unchanged).

    ``ended``: the episode ended here (terminated or truncated; default: ``terminated``).
    """
    i = buf.ptr
    cap = buf.reward.shape[0]

    def put(arr: jax.Array, x: jax.Array) -> jax.Array:
        return arr.at[i].set(jnp.where(valid, x, arr[i]))

    return Buffer(put(buf.obs, obs), put(buf.action, action), put(buf.reward, reward),
                  put(buf.next_obs, next_obs), put(buf.terminated, terminated.astype(jnp.float32)),
                  put(buf.ended, jnp.asarray(terminated if ended is None else ended, jnp.float32)),
                  jnp.where(valid, (i + 1) % cap, i),
                  jnp.where(valid, jnp.minimum(buf.size + 1, cap), buf.size))


def buffer_sample(key: jax.Array, buf: Buffer, max_batch: int, n: int | None = None) -> Batch:
    """max_batch transitions uniformly with replacement from the filled part.

    ``n``: keep only the first n of those max_batch draws (the same indices whatever n).
    """
    idx = _draw(key, buf, max_batch, n)
    return Batch(buf.obs[idx], buf.action[idx], buf.reward[idx], buf.next_obs[idx],
                 buf.terminated[idx])


def _draw(key: jax.Array, buf: Buffer, max_batch: int, n: int | None) -> jax.Array:
    idx = jax.random.randint(key, (max_batch,), 0, jnp.maximum(buf.size, 1))
    return idx if n is None else idx[:n]


def buffer_sample_nstep(key: jax.Array, buf: Buffer, max_batch: int, n_step: int,
                        gamma: jax.Array, n: int | None = None) -> Batch:
    """As ``buffer_sample`` (the same draws), with n-step returns (Sutton 1988; as in D4PG and
    Rainbow, without off-policy correction): from a drawn transition i, the discounted sum of
    the rewards of up to ``n_step`` consecutive transitions i, i+1, ... of the same episode,
    stopping after the one that ended it or at the newest written; s' and terminated are
    those of the last one summed, and ``discount`` is gamma^m for m rewards summed.
    """
    idx = _draw(key, buf, max_batch, n)
    cap = buf.reward.shape[0]
    ahead = (buf.ptr - 1 - idx) % cap  # transitions written after i
    ret = jnp.zeros(idx.shape, jnp.float32)
    disc = jnp.ones(idx.shape, jnp.float32)
    last, alive = idx, jnp.ones(idx.shape, bool)
    for k in range(n_step):
        j = (idx + k) % cap
        use = alive & (k <= ahead)
        ret = ret + jnp.where(use, disc * buf.reward[j], 0.0)
        last = jnp.where(use, j, last)
        disc = jnp.where(use, disc * gamma, disc)
        alive = use & (buf.ended[j] == 0.0)
    return Batch(buf.obs[idx], buf.action[idx], ret, buf.next_obs[last], buf.terminated[last],
                 disc)
