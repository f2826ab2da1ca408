"""Ornstein-Uhlenbeck exploration noise, one process per action dimension."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddpg_jax.config import DDPGConfig


def ou_reset(config: DDPGConfig) -> jax.Array:
    """Initial OU state x_0 = mu (Algorithm 1, line 6: a fresh process per episode)."""
    return jnp.asarray(config.ou_mu, jnp.float32)


def ou_step(key: jax.Array, x: jax.Array, config: DDPGConfig) -> jax.Array:
    """One Euler-Maruyama step: x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1)."""
    theta = jnp.asarray(config.ou_theta, jnp.float32)
    mu = jnp.asarray(config.ou_mu, jnp.float32)
    sigma = jnp.asarray(config.ou_sigma, jnp.float32)
    eps = jax.random.normal(key, x.shape, jnp.float32)
    return x + theta * (mu - x) * config.ou_dt + sigma * jnp.sqrt(config.ou_dt) * eps
