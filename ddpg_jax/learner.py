"""One whale's networks, optimisers and its DDPG update (Eq. 10-14)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optax
from flax import struct

from ddpg_jax.config import DDPGConfig
from ddpg_jax.losses import actor_loss, batch_mask, critic_loss, td_target
from ddpg_jax.networks import Params, init_actor, init_critic
from ddpg_jax.replay import Batch


@struct.dataclass
class Learner:
    """Main and target networks with their Adam states (learning rate held as data)."""

    actor: Params
    critic: Params
    target_actor: Params
    target_critic: Params
    actor_opt: optax.OptState
    critic_opt: optax.OptState


def make_optimizer() -> optax.GradientTransformation:
    """Adam with an injected (per-whale, data) learning rate."""
    return optax.inject_hyperparams(optax.adam)(learning_rate=1e-3)


def _with_lr(opt_state: optax.OptState, lr: jax.Array) -> optax.OptState:
    """Set the injected learning rate of an Adam state."""
    hyper = dict(opt_state.hyperparams)
    hyper["learning_rate"] = jnp.asarray(lr, jnp.float32)
    return opt_state._replace(hyperparams=hyper)


def learner_init(key: jax.Array, obs_dim: int, actor_lr: jax.Array, critic_lr: jax.Array,
                 config: DDPGConfig) -> Learner:
    """Random main networks, targets equal to them (Algorithm 3, lines 6-7), fresh Adam."""
    ka, kc = jax.random.split(key)
    actor = init_actor(ka, obs_dim, config)
    if config.twin_critics:  # two critics stacked on a leading axis (ddpg_jax.losses)
        critic = jax.vmap(lambda k: init_critic(k, obs_dim, config))(jax.random.split(kc))
    else:
        critic = init_critic(kc, obs_dim, config)
    opt = make_optimizer()
    return Learner(actor, critic, actor, critic,
                   _with_lr(opt.init(actor), actor_lr), _with_lr(opt.init(critic), critic_lr))


def soft_update(target: Params, online: Params, tau: jax.Array) -> Params:
    """Eq. 12 / 14: target <- tau online + (1 - tau) target."""
    return jax.tree_util.tree_map(lambda t, o: tau * o + (1.0 - tau) * t, target, online)


def ddpg_update(learner: Learner, batch: Batch, gamma: jax.Array, tau: jax.Array,
                batch_size: jax.Array, config: DDPGConfig, key: jax.Array | None = None,
                update_index: jax.Array | None = None
                ) -> tuple[Learner, jax.Array, jax.Array]:
    """One DDPG update: critic (Eq. 10-11), actor (Eq. 13), soft targets (Eq. 12, 14).

    Args:
      learner: the whale's networks and optimiser states.
      batch: a padded minibatch of ``config.max_batch_size`` transitions.
      gamma, tau, batch_size: the whale's hyperparameters (scalars, data).
      config: static config.
      key: randomness of the update (only ``config.target_noise`` uses it).
      update_index: how many updates the whale made before this one; with
        ``config.policy_delay`` d > 1 the actor and the targets move only when it is a
        multiple of d (TD3), the critic on every update.
    Returns:
      (new learner, critic loss, actor loss).
    """
    opt = make_optimizer()
    w = batch_mask(batch.reward.shape[0], batch_size)
    y = td_target(learner.target_actor, learner.target_critic, batch, gamma, config, key)
    c_loss, c_grad = jax.value_and_grad(critic_loss)(learner.critic, batch, y, w, config)
    c_upd, c_opt = opt.update(c_grad, learner.critic_opt, learner.critic)
    critic = optax.apply_updates(learner.critic, c_upd)
    a_loss, a_grad = jax.value_and_grad(actor_loss)(learner.actor, critic, batch, w, config)
    a_upd, a_opt = opt.update(a_grad, learner.actor_opt, learner.actor)
    actor = optax.apply_updates(learner.actor, a_upd)
    new = Learner(actor, critic, soft_update(learner.target_actor, actor, tau),
                  soft_update(learner.target_critic, critic, tau), a_opt, c_opt)
    if config.policy_delay > 1:
        if update_index is None:
            raise ValueError("ddpg_update: policy_delay > 1 needs update_index")
        move = jnp.asarray(update_index) % config.policy_delay == 0
        pick = lambda n_, o_: jax.tree_util.tree_map(  # noqa: E731
            lambda a_, b_: jnp.where(move, a_, b_), n_, o_)
        new = new.replace(actor=pick(actor, learner.actor),
                          target_actor=pick(new.target_actor, learner.target_actor),
                          target_critic=pick(new.target_critic, learner.target_critic),
                          actor_opt=pick(a_opt, learner.actor_opt))
    return new, c_loss, a_loss


def all_finite(tree: object) -> jax.Array:
    """True iff every leaf of a tree is finite."""
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.bool_(True)
