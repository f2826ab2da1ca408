"""DDPG losses (Eq. 10, 11, 13) with a per-whale batch size as a mask over a padded batch."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ddpg_jax.config import DDPGConfig
from ddpg_jax.networks import Params, actor_apply, actor_output, actor_preact, critic_apply
from ddpg_jax.replay import Batch


def batch_mask(max_batch: int, batch_size: jax.Array) -> jax.Array:
    """Weights 1/b on the first b of max_batch samples, 0 elsewhere (mean over exactly b)."""
    b = jnp.clip(batch_size, 1, max_batch)
    return (jnp.arange(max_batch) < b).astype(jnp.float32) / b.astype(jnp.float32)


def target_action(target_actor: Params, next_obs: jax.Array, config: DDPGConfig,
                  key: jax.Array | None = None) -> jax.Array:
    """mu'(s'), or with ``config.target_noise`` s > 0 TD3's target policy smoothing
    (Fujimoto et al. 2018, not in the paper): mu'(s') + clip(s N(0, 1), -c, c) h, clipped to
    the action bounds, h each action's half-range, c ``config.target_noise_clip``."""
    a_next = actor_apply(target_actor, next_obs, config)
    if config.target_noise == 0.0:
        return a_next
    if key is None:
        raise ValueError("target_action: target_noise > 0 needs a key")
    low = jnp.asarray(config.action_low, jnp.float32)
    high = jnp.asarray(config.action_high, jnp.float32)
    eps = config.target_noise * jax.random.normal(key, a_next.shape, a_next.dtype)
    eps = jnp.clip(eps, -config.target_noise_clip, config.target_noise_clip)
    return jnp.clip(a_next + eps * 0.5 * (high - low), low, high)


def critic_values(critic: Params, obs: jax.Array, action: jax.Array, config: DDPGConfig | None
                  ) -> jax.Array:
    """Q of every critic: [C, ...] with C = 2 under ``config.twin_critics`` (their parameters
    stacked on a leading axis), else 1."""
    if config is not None and config.twin_critics:
        return jax.vmap(critic_apply, in_axes=(0, None, None))(critic, obs, action)
    return critic_apply(critic, obs, action)[None]


def first_critic(critic: Params, config: DDPGConfig | None) -> Params:
    """The critic the actor follows (TD3: the first of the twins)."""
    if config is not None and config.twin_critics:
        return jax.tree_util.tree_map(lambda x: x[0], critic)
    return critic


def td_target(target_actor: Params, target_critic: Params, batch: Batch, gamma: jax.Array,
              config: DDPGConfig, key: jax.Array | None = None) -> jax.Array:
    """Eq. 11: y = r + gamma (1 - terminated) Q'(s', a') with a' = ``target_action``
    (mu'(s') unless target smoothing is on); truncation bootstraps. Twin critics: the smaller
    of the two target Q' (TD3's clipped double-Q). n-step batches: y = R + gamma^m (1 -
    terminated) Q'(s_(t+m), a') with R their summed rewards."""
    a_next = target_action(target_actor, batch.next_obs, config, key)
    q_next = jnp.min(critic_values(target_critic, batch.next_obs, a_next, config), axis=0)
    discount = gamma if batch.discount is None else batch.discount  # n-step: gamma^m
    return batch.reward + discount * (1.0 - batch.terminated) * q_next


def critic_loss(critic: Params, batch: Batch, y: jax.Array, weights: jax.Array,
                config: DDPGConfig | None = None) -> jax.Array:
    """Eq. 10: L = 1/b sum_i (y_i - Q(s_i, a_i))^2 over the whale's own b samples (twin
    critics: the sum of both critics' losses, against the same y)."""
    err = jax.lax.stop_gradient(y)[None] - critic_values(critic, batch.obs, batch.action, config)
    return jnp.sum(weights[None] * err * err)


def actor_loss(actor: Params, critic: Params, batch: Batch, weights: jax.Array,
               config: DDPGConfig) -> jax.Array:
    """Eq. 13 as a loss: -1/b sum_i Q(s_i, mu(s_i)); its gradient is the DPG of Eq. 13.

    With ``config.actor_preact_penalty`` c > 0 (not in the paper), plus c times the mean
    square of the squashed heads' pre-activations, which keeps tanh/sigmoid heads out of
    saturation, where the DPG through them vanishes.
    """
    critic = first_critic(critic, config)
    if config.actor_preact_penalty == 0.0:
        q = critic_apply(critic, batch.obs, actor_apply(actor, batch.obs, config))
        return -jnp.sum(weights * q)
    z = actor_preact(actor, batch.obs, config)
    q = critic_apply(critic, batch.obs, actor_output(z, config))
    squashed = (jnp.ones(config.actor_outputs, jnp.float32) if config.pedal_head else
                jnp.asarray([h != "linear" for h in config.actor_heads], jnp.float32))
    pen = jnp.sum(squashed * z * z, axis=-1) / jnp.maximum(jnp.sum(squashed), 1.0)
    return jnp.sum(weights * (config.actor_preact_penalty * pen - q))
