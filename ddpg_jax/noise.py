"""Exploration: the behaviour policy a_t = mu(s_t) + N_t (Algorithm 3, line 14), three kinds.

``DDPGConfig.noise`` picks the kind; every kind is scaled by ``eps``, which falls linearly
from 1 to 0 over ``DDPGConfig.explore_steps`` env steps of the whale (None: eps = 1 always):

- ``"ou"``: an Ornstein-Uhlenbeck state x_t (Lillicrap et al. 2016, Sec. 7: theta 0.15,
  sigma 0.2) added to the actor's output, a_t = mu(s_t) + eps x_t; a fresh process
  (x_0 = ou_mu) every episode.
- ``"annealed"``: the form of the DDPG-on-TORCS reference code (yanpanlau/DDPG-Keras-Torcs,
  ddpg.py; the paper's ref. 45), applied to the action itself:
  a_t = a + eps (theta (mu - a) + sigma N(0, 1)) with a = mu(s_t), per action dimension
  (there: steer (0.6, 0, 0.3), accel (1, 0.5, 0.1), brake (1, -0.1, 0.05), eps over 100,000
  steps). With theta = 1 and eps = 1 the actor's accel and brake are replaced by mu + sigma N.
  Its "stochastic brake" (commented out there): with probability ``stochastic_brake`` per
  step the brake uses (theta, mu, sigma) = ``brake_explore`` (there 0.1 and (1, 0.2, 0.1)).
  Brake bursts (``brake_burst_rate``; not in the reference code): a single-step brake
  barely slows the car (0.2 brake for 0.02 s), so the critic never sees what braking does
  and the actor learns to arrive at corners too fast. With probability ``brake_burst_rate *
  eps`` per step a burst starts; for ``brake_burst_steps`` steps the brake is explored with
  (theta, mu, sigma) = ``brake_burst`` (default (1, 0.5, 0.2): about half brake for 0.5 s).
  The burst's countdown is the carried noise state's brake entry.
  Correlated N (``noise_corr_steps``, per dimension; not in the reference code): the N(0, 1)
  of the form above becomes an AR(1) process with unit variance and that correlation time
  (env steps; rho = exp(-1 / T)), carried in the noise state and 0 at an episode's start:
  at 50 Hz white noise on the pedals averages out within a few steps, so the car's speed
  never explores; T = 25 (0.5 s) holds a pedal deviation long enough to change the speed
  (the temporally correlated exploration that Lillicrap et al. chose OU for).
- ``"none"``: the greedy actor.

At eps = 0 every kind is the greedy policy, so a schedule that reaches 0 trains towards the
policy that is validated. ``behaviour_mean`` is the deterministic part of the behaviour at a
given eps (what a validation of "the policy training converged to" runs).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddpg_jax.config import DDPGConfig

NOISE_KINDS = ("ou", "annealed", "none")


def ou_reset(config: DDPGConfig) -> jax.Array:
    """Initial noise state: OU x_0 = mu (Algorithm 1, line 6: a fresh process per episode);
    with brake bursts, no burst running (the state's brake entry is the countdown)."""
    if config.noise == "annealed" and (config.brake_burst_rate > 0.0
                                       or config.noise_corr_steps is not None):
        return jnp.zeros(config.action_dim, jnp.float32)
    return jnp.asarray(config.ou_mu, jnp.float32)


def ou_step(key: jax.Array, x: jax.Array, config: DDPGConfig) -> jax.Array:
    """One Euler-Maruyama step: x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1)."""
    theta = jnp.asarray(config.ou_theta, jnp.float32)
    mu = jnp.asarray(config.ou_mu, jnp.float32)
    sigma = jnp.asarray(config.ou_sigma, jnp.float32)
    eps = jax.random.normal(key, x.shape, jnp.float32)
    return x + theta * (mu - x) * config.ou_dt + sigma * jnp.sqrt(config.ou_dt) * eps


def explore_scale(steps: jax.Array, config: DDPGConfig) -> jax.Array:
    """eps after ``steps`` env steps: 1 - steps / explore_steps, clipped to [0, 1]."""
    if config.explore_steps is None:
        return jnp.float32(1.0)
    s = jnp.asarray(steps, jnp.float32)
    return jnp.clip(1.0 - s / float(config.explore_steps), 0.0, 1.0)


def _annealed_params(key: jax.Array, config: DDPGConfig) -> tuple[jax.Array, ...]:
    theta = jnp.asarray(config.ou_theta, jnp.float32)
    mu = jnp.asarray(config.ou_mu, jnp.float32)
    sigma = jnp.asarray(config.ou_sigma, jnp.float32)
    if config.stochastic_brake > 0.0:
        b = config.action_dim - 1  # the brake is the last action dimension
        hit = jax.random.uniform(key) < config.stochastic_brake
        bt, bm, bs = (jnp.float32(v) for v in config.brake_explore)
        theta = theta.at[b].set(jnp.where(hit, bt, theta[b]))
        mu = mu.at[b].set(jnp.where(hit, bm, mu[b]))
        sigma = sigma.at[b].set(jnp.where(hit, bs, sigma[b]))
    return theta, mu, sigma


def annealed_noise(key: jax.Array, a: jax.Array, eps: jax.Array, config: DDPGConfig,
                   z: jax.Array | None = None) -> jax.Array:
    """The reference code's noise eps (theta (mu - a) + sigma N(0, 1)) for actor output a;
    ``z``: the N(0, 1) values to use (correlated noise) instead of fresh ones."""
    k_n, k_b = jax.random.split(key)
    theta, mu, sigma = _annealed_params(k_b, config)
    z = jax.random.normal(k_n, a.shape, jnp.float32) if z is None else z
    return eps * (theta * (mu - a) + sigma * z)


def correlated_normal(key: jax.Array, z: jax.Array, config: DDPGConfig) -> jax.Array:
    """One AR(1) step of unit stationary variance per dimension: rho z + sqrt(1 - rho^2) N;
    rho = exp(-1 / T) for correlation time T (``noise_corr_steps``; T = 0: white)."""
    t = jnp.asarray(config.noise_corr_steps, jnp.float32)
    rho = jnp.where(t > 0.0, jnp.exp(-1.0 / jnp.maximum(t, 1e-6)), 0.0)
    n = jax.random.normal(key, z.shape, jnp.float32)
    return rho * z + jnp.sqrt(1.0 - rho * rho) * n


def brake_bursts(key: jax.Array, a: jax.Array, n: jax.Array, state: jax.Array, eps: jax.Array,
                 config: DDPGConfig) -> tuple[jax.Array, jax.Array]:
    """Replace the brake entry of annealed noise ``n`` inside a burst; advance the countdown.

    Returns (noise, new state); state[brake] is the steps left in the running burst.
    """
    b = config.action_dim - 1  # the brake is the last action dimension
    k_start, k_n = jax.random.split(key)
    left = state[b]
    start = (left <= 0.0) & (jax.random.uniform(k_start) < config.brake_burst_rate * eps)
    left = jnp.where(start, jnp.float32(config.brake_burst_steps), left)
    bt, bm, bs = (jnp.float32(v) for v in config.brake_burst)
    burst = eps * (bt * (bm - a[b]) + bs * jax.random.normal(k_n, (), jnp.float32))
    on = left > 0.0
    n = n.at[b].set(jnp.where(on, burst, n[b]))
    return n, state.at[b].set(jnp.where(on, left - 1.0, left))


def behaviour_mean(a: jax.Array, eps: jax.Array, config: DDPGConfig) -> jax.Array:
    """The noise-free part of the behaviour policy at eps for actor output a (unclipped).

    ou: a + eps ou_mu (the OU's stationary mean); annealed: a + eps theta (mu - a) (without
    the stochastic brake); none: a. At eps = 0 all are a.
    """
    mu = jnp.asarray(config.ou_mu, jnp.float32)
    if config.noise == "ou":
        return a + eps * mu
    if config.noise == "annealed":
        return a + eps * jnp.asarray(config.ou_theta, jnp.float32) * (mu - a)
    return a
