"""The batched env that DDPG consumes, and vmap_env to batch a single-car gymnax-style env.

A batched env steps N cars at once (one per whale) with shared ``params``:

    obs, state = benv.reset(keys, params)                       # keys [N], obs [N, D]
    obs, state, reward, terminated, truncated, info = benv.step(keys, state, actions, params)

``info["terminal_obs"]`` [N, D] is the observation before any auto-reset (s' for the
replay buffer) and ``info["distance"]`` [N] the metres advanced this step. ``terminated``
means no bootstrap (off track, backwards); ``truncated`` (time limit) bootstraps.
Optional ``info["invalid"]`` [N] bool: an episode that ends with it set is not scored (the
trainer drops its reward from the fitness and drives another episode in its place).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax


@runtime_checkable
class BatchEnv(Protocol):
    """N cars stepped as one batch (a vmapped JAX env or one io_callback to N TORCS cars)."""

    obs_dim: int
    action_dim: int

    def reset(self, keys: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        """Reset all N cars: (obs [N, D], state)."""
        ...

    def step(self, keys: jax.Array, state: Any, actions: jax.Array, params: Any
             ) -> tuple[jax.Array, Any, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
        """Step all N cars with auto-reset: (obs, state, reward, terminated, truncated, info)."""
        ...


class VmapEnv:
    """A single-car functional env batched over a leading axis with jax.vmap (params shared).

    Hashable by the wrapped env, so it can be a static argument under jit.
    """

    def __init__(self, env: Any):
        self.env = env
        self.obs_dim = int(getattr(env, "obs_dim", 29))
        self.action_dim = int(getattr(env, "action_dim", 3))

    def default_params(self, *args: Any, **kwargs: Any) -> Any:
        """Forward to the wrapped env's default_params."""
        return self.env.default_params(*args, **kwargs)

    def reset(self, keys: jax.Array, params: Any) -> tuple[jax.Array, Any]:
        """vmap(env.reset) over the keys."""
        return jax.vmap(self.env.reset, in_axes=(0, None))(keys, params)

    def step(self, keys: jax.Array, state: Any, actions: jax.Array, params: Any
             ) -> tuple[jax.Array, Any, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
        """vmap(env.step) over keys, states and actions."""
        return jax.vmap(self.env.step, in_axes=(0, 0, 0, None))(keys, state, actions, params)

    def __hash__(self) -> int:
        return hash((VmapEnv, self.env))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, VmapEnv) and other.env == self.env

    def __repr__(self) -> str:
        return f"VmapEnv({self.env!r})"


def vmap_env(env: Any) -> VmapEnv:
    """Batch a single-car gymnax-style env (reset(key, params), step(key, s, a, params))."""
    for name in ("reset", "step"):
        if not callable(getattr(env, name, None)):
            raise TypeError(f"vmap_env: env {env!r} has no callable {name}(...)")
    return VmapEnv(env)
