"""Greedy (noise-free) evaluation of a batch of trained actors (paper Table 6, Fig. 7)."""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ddpg_jax.config import DDPGConfig
from ddpg_jax.env_api import BatchEnv
from ddpg_jax.networks import Params, actor_apply
from ddpg_jax.noise import behaviour_mean
from ddpg_jax.train import whale_keys


@functools.lru_cache(maxsize=32)
def _make_eval(benv: BatchEnv, config: DDPGConfig, n_episodes: int,
               max_total_steps: int | None, with_eps: bool = False) -> Any:
    """A jitted evaluation loop, cached per (env, config, K, step cap, eps or not)."""
    low, high = jnp.asarray(config.action_low), jnp.asarray(config.action_high)

    def policy(actor: Params, obs: jax.Array, eps: jax.Array) -> jax.Array:
        a = actor_apply(actor, obs, config)
        if not with_eps:
            return a
        return jnp.clip(behaviour_mean(a, eps, config), low, high)

    def run(keys: jax.Array, actor: Params, env_params: Any, eps: jax.Array
            ) -> dict[str, jax.Array]:
        n = keys.shape[0]
        ks = jax.vmap(jax.random.split)(keys)
        obs, env_state = benv.reset(ks[:, 0], env_params)
        z = lambda dt: jnp.zeros((n, n_episodes), dt)  # noqa: E731
        c0 = dict(key=ks[:, 1], obs=jnp.asarray(obs, jnp.float32), env_state=env_state,
                  ep=jnp.zeros(n, jnp.int32), t=jnp.int32(0),
                  r=jnp.zeros(n), s=jnp.zeros(n, jnp.int32), d=jnp.zeros(n),
                  rec_r=z(jnp.float32), rec_s=z(jnp.int32), rec_d=z(jnp.float32))

        def cond(c: dict) -> jax.Array:
            go = jnp.any(c["ep"] < n_episodes)
            return go if max_total_steps is None else go & (c["t"] < max_total_steps)

        def body(c: dict) -> dict:
            kk = jax.vmap(jax.random.split)(c["key"])
            active = c["ep"] < n_episodes
            a = jax.vmap(policy)(actor, c["obs"], eps)
            a = jnp.where(active[:, None], a, jnp.zeros_like(a))
            obs, env_state, r, term, trunc, info = benv.step(kk[:, 1], c["env_state"], a,
                                                             env_params)
            af = active.astype(jnp.float32)
            er = c["r"] + af * jnp.asarray(r, jnp.float32)
            es = c["s"] + active
            ed = c["d"] + af * jnp.asarray(info["distance"], jnp.float32)
            end = active & (term | trunc)
            rows = jnp.arange(n)
            j = jnp.minimum(c["ep"], n_episodes - 1)

            def put(arr: jax.Array, v: jax.Array) -> jax.Array:
                return arr.at[rows, j].set(jnp.where(end, v, arr[rows, j]))

            return dict(key=kk[:, 0], obs=jnp.asarray(obs, jnp.float32), env_state=env_state,
                        ep=c["ep"] + end, t=c["t"] + 1,
                        r=jnp.where(end, 0.0, er), s=jnp.where(end, 0, es),
                        d=jnp.where(end, 0.0, ed),
                        rec_r=put(c["rec_r"], er), rec_s=put(c["rec_s"], es),
                        rec_d=put(c["rec_d"], ed))

        c = jax.lax.while_loop(cond, body, c0)
        return {"episode_reward": c["rec_r"], "episode_steps": c["rec_s"],
                "episode_distance": c["rec_d"], "episodes": c["ep"]}

    return jax.jit(run)


def evaluate(key: jax.Array, benv: BatchEnv, env_params: Any, actor: Params,
             config: DDPGConfig, n_episodes: int = 10,
             max_total_steps: int | None = None, explore_eps: Any = None
             ) -> dict[str, np.ndarray]:
    """Run N greedy actors (leading axis N on ``actor``) for K episodes each, no noise.

    With ``explore_eps`` (a scalar or [N]) each agent runs instead the noise-free part of its
    behaviour policy at that eps (``ddpg_jax.noise.behaviour_mean``; ``Trainer.explore_eps``
    gives a trained state's), the policy its training converged to; at eps 0, the actor.

    Episodes end by the env's own terminated/truncated (e.g. Alpine-1 with max_steps 10,000,
    as in the paper's Section 5.4).

    Args:
      key: one key (split per agent) or N keys.
      benv: batched env with N cars; env_params: its params.
      actor: actor parameters with a leading agent axis.
      config: the DDPGConfig the actors were built with (widths, heads).
      n_episodes: K episodes per agent.
      max_total_steps: optional cap on env steps (unfinished episodes are left unrecorded).
    Returns:
      NumPy dict: episode_reward, episode_steps, episode_distance, mean_reward_per_step
      ([N, K]), episodes ([N], completed), episode_mask ([N, K]).
    """
    if int(n_episodes) < 1:
        raise ValueError(f"evaluate: n_episodes={n_episodes}; allowed: an integer >= 1")
    n = int(jax.tree_util.tree_leaves(actor)[0].shape[0])
    keys = whale_keys(key, n)
    eps = jnp.broadcast_to(jnp.asarray(0.0 if explore_eps is None else explore_eps,
                                       jnp.float32), (n,))
    run = _make_eval(benv, config, int(n_episodes), max_total_steps, explore_eps is not None)
    out = jax.device_get(run(keys, actor, env_params, eps))
    out = {k: np.asarray(v) for k, v in out.items()}
    out["episode_mask"] = np.arange(n_episodes)[None] < out["episodes"][:, None]
    steps = np.maximum(out["episode_steps"], 1)
    out["mean_reward_per_step"] = np.where(out["episode_mask"],
                                           out["episode_reward"] / steps, np.nan)
    return out
