"""Actor and critic of the paper's Table 3 as pure functions over parameter dicts.

Actor: obs -> 300 -> 300 -> action, steer through tanh, accel and brake through sigmoid.
Critic: obs -> 600 -> [600 with the action entering here] -> Q.
Hidden layers use the fan-in uniform init of Lillicrap et al. (U[-1/sqrt(f), 1/sqrt(f)]);
output layers U[-3e-3, 3e-3] (Table 3), or ``DDPGConfig.final_init``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from ddpg_jax.config import DDPGConfig

Params = dict[str, Any]


def _dense(key: jax.Array, n_in: int, n_out: int, scale: float | None = None) -> Params:
    """A dense layer with U[-s, s] weights and biases, s = scale or 1/sqrt(fan_in)."""
    s = (1.0 / n_in**0.5) if scale is None else scale
    kw, kb = jax.random.split(key)
    return {"w": jax.random.uniform(kw, (n_in, n_out), jnp.float32, -s, s),
            "b": jax.random.uniform(kb, (n_out,), jnp.float32, -s, s)}


def _final_scale(config: DDPGConfig) -> float | None:
    """The output layers' init half-width (None: fan-in, as PyTorch's default)."""
    return None if config.final_init == "fan_in" else float(config.final_init)


def init_actor(key: jax.Array, obs_dim: int, config: DDPGConfig) -> Params:
    """Actor parameters: hidden layers h0, h1, ..., output layer out."""
    sizes = (obs_dim, *config.actor_hidden)
    keys = jax.random.split(key, len(sizes))
    p = {f"h{i}": _dense(keys[i], sizes[i], sizes[i + 1]) for i in range(len(sizes) - 1)}
    p["out"] = _dense(keys[-1], sizes[-1], config.actor_outputs, _final_scale(config))
    return p


def init_critic(key: jax.Array, obs_dim: int, config: DDPGConfig) -> Params:
    """Critic parameters: h0 (obs), h1 (h0 output) and a1 (action) into layer 2, out."""
    h0, h1 = config.critic_hidden
    k0, k1, k2, k3 = jax.random.split(key, 4)
    fan1 = h0 + config.action_dim
    l1 = _dense(k1, h0, h1, 1.0 / fan1**0.5)
    wa = jax.random.uniform(k2, (config.action_dim, h1), jnp.float32,
                            -1.0 / fan1**0.5, 1.0 / fan1**0.5)
    return {"h0": _dense(k0, obs_dim, h0), "h1": l1, "a1": {"w": wa},
            "out": _dense(k3, h1, 1, _final_scale(config))}


def apply_heads(x: jax.Array, heads: tuple[str, ...]) -> jax.Array:
    """Per-dimension output activations (tanh / sigmoid / linear)."""
    cols = []
    for i, h in enumerate(heads):
        c = x[..., i]
        cols.append(jnp.tanh(c) if h == "tanh" else jax.nn.sigmoid(c) if h == "sigmoid" else c)
    return jnp.stack(cols, axis=-1)


def actor_output(z: jax.Array, config: DDPGConfig) -> jax.Array:
    """The action from the output layer's pre-activations z: per-dimension heads, or with
    ``config.pedal_head`` (steer, p) -> (tanh steer, max(tanh p, 0), max(-tanh p, 0))."""
    if not config.pedal_head:
        return apply_heads(z, config.actor_heads)
    pedal = jnp.tanh(z[..., 1])
    return jnp.stack([jnp.tanh(z[..., 0]), jax.nn.relu(pedal), jax.nn.relu(-pedal)], axis=-1)


def actor_preact(params: Params, obs: jax.Array, config: DDPGConfig) -> jax.Array:
    """The actor's output layer before its heads: obs [..., D] -> [..., A]."""
    x = obs
    for i in range(len(config.actor_hidden)):
        x = jax.nn.relu(x @ params[f"h{i}"]["w"] + params[f"h{i}"]["b"])
    return x @ params["out"]["w"] + params["out"]["b"]


def actor_apply(params: Params, obs: jax.Array, config: DDPGConfig) -> jax.Array:
    """mu(s | theta): obs [..., D] -> action [..., A]."""
    return actor_output(actor_preact(params, obs, config), config)


def critic_apply(params: Params, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Q(s, a | omega): obs [..., D], action [..., A] -> Q [...]."""
    x = jax.nn.relu(obs @ params["h0"]["w"] + params["h0"]["b"])
    x = jax.nn.relu(x @ params["h1"]["w"] + action @ params["a1"]["w"] + params["h1"]["b"])
    return (x @ params["out"]["w"] + params["out"]["b"])[..., 0]


def n_params(params: Params) -> int:
    """Number of scalars in a parameter tree."""
    return sum(int(x.size) for x in jax.tree_util.tree_leaves(params))
