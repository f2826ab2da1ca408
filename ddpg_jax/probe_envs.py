"""Tiny single-car envs with known optimal Q (gymnax-style), for tests and examples.

``CountdownEnv``: reward 1 every step, episode of ``horizon`` steps; the observation holds
the step index t/horizon in dim 0. With ``terminal=True`` the last step terminates, so
Q(t) = (1 - gamma^(H - t)) / (1 - gamma); with ``terminal=False`` it is truncated and
bootstraps, so Q(t) = 1 / (1 - gamma) for every t. With ``terminal=None`` each episode
draws its mode at reset and shows it in dim 1 (1 = terminated), so one critic must learn both.

``BanditEnv``: one-step episodes (always terminated): obs ~ U[-1, 1]^D, reward
1 - (steer - obs_0)^2 - (accel - c)^2 - brake^2, so Q*(s, a) = r(s, a) and the optimal
action is (obs_0, c, 0).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct


@struct.dataclass
class ProbeParams:
    """Params of the probe envs (shared by all cars)."""

    max_steps: int = struct.field(pytree_node=False, default=10)


@struct.dataclass
class ProbeState:
    """Step counter and current observation."""

    t: jax.Array
    obs: jax.Array


def _info(terminal_obs: jax.Array, distance: jax.Array) -> dict[str, jax.Array]:
    return {"terminal_obs": terminal_obs, "distance": distance}


class CountdownEnv:
    """Reward 1 per step, ``horizon`` steps, then terminated or truncated (see module doc)."""

    def __init__(self, horizon: int = 10, terminal: bool | None = True, obs_dim: int = 29,
                 action_dim: int = 3):
        self.horizon, self.terminal = int(horizon), terminal
        self.obs_dim, self.action_dim = int(obs_dim), int(action_dim)

    def default_params(self, **kwargs: Any) -> ProbeParams:
        """Params with max_steps = horizon."""
        return ProbeParams(max_steps=kwargs.get("max_steps", self.horizon))

    def _obs(self, t: jax.Array, mode: jax.Array | float = 1.0) -> jax.Array:
        z = jnp.zeros(self.obs_dim, jnp.float32).at[0].set(t / self.horizon)
        return z.at[1].set(mode) if self.terminal is None else z

    def _mode(self, key: jax.Array) -> jax.Array:
        if self.terminal is None:
            return (jax.random.uniform(key) < 0.5).astype(jnp.float32)
        return jnp.float32(self.terminal)

    def reset(self, key: jax.Array, params: ProbeParams) -> tuple[jax.Array, ProbeState]:
        """Start at t = 0."""
        t, mode = jnp.int32(0), self._mode(key)
        obs = self._obs(t, mode)
        return obs, ProbeState(t, obs)

    def step(self, key: jax.Array, state: ProbeState, action: jax.Array, params: ProbeParams):
        """Advance t; done at the horizon (auto-reset)."""
        mode = state.obs[1] if self.terminal is None else jnp.float32(self.terminal)
        t = state.t + 1
        done = t >= self.horizon
        term = done & (mode > 0.5)
        trunc = done & (mode <= 0.5)
        # s' of the last step is the t = 0 observation: the time limit is not observable, so
        # a truncated episode is a cut of an endless one and Q = 1 / (1 - gamma) everywhere.
        next_obs = self._obs(t % self.horizon, mode)
        obs_r, st_r = self.reset(key, params)
        st = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), st_r,
                                    ProbeState(t, next_obs))
        return (st.obs, st, jnp.float32(1.0), term, trunc, _info(next_obs, jnp.float32(1.0)))

    def q_star(self, t: Any, gamma: float, terminal: bool = True) -> np.ndarray:
        """The true Q at step index t (any action) in the terminated or truncated mode."""
        t = np.asarray(t, np.float64)
        if terminal:
            return (1.0 - gamma ** (self.horizon - t)) / (1.0 - gamma)
        return np.full_like(t, 1.0 / (1.0 - gamma))

    def __hash__(self) -> int:
        return hash((type(self), self.horizon, self.terminal, self.obs_dim, self.action_dim))

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and hash(self) == hash(other)


class BanditEnv:
    """One-step episodes with reward 1 - (a0 - s0)^2 - (a1 - c)^2 - a2^2 (see module doc)."""

    def __init__(self, obs_dim: int = 29, accel_target: float = 0.7):
        self.obs_dim, self.action_dim, self.c = int(obs_dim), 3, float(accel_target)

    def default_params(self, **kwargs: Any) -> ProbeParams:
        """Params with max_steps = 1."""
        return ProbeParams(max_steps=1)

    def reset(self, key: jax.Array, params: ProbeParams) -> tuple[jax.Array, ProbeState]:
        """A random observation."""
        obs = jax.random.uniform(key, (self.obs_dim,), jnp.float32, -1.0, 1.0)
        return obs, ProbeState(jnp.int32(0), obs)

    def reward(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        """r(s, a) = Q*(s, a)."""
        a = jnp.clip(action, jnp.array([-1.0, 0.0, 0.0]), jnp.array([1.0, 1.0, 1.0]))
        return 1.0 - (a[..., 0] - obs[..., 0]) ** 2 - (a[..., 1] - self.c) ** 2 - a[..., 2] ** 2

    def step(self, key: jax.Array, state: ProbeState, action: jax.Array, params: ProbeParams):
        """Reward, terminate, reset."""
        r = self.reward(state.obs, action)
        obs, new = self.reset(key, params)
        return obs, new, r, jnp.bool_(True), jnp.bool_(False), _info(state.obs, jnp.float32(0.0))

    def __hash__(self) -> int:
        return hash((BanditEnv, self.obs_dim, self.c))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, BanditEnv) and hash(self) == hash(other)


class RandomLengthEnv(CountdownEnv):
    """CountdownEnv whose episodes also terminate with probability ``p_end`` each step.

    Episode lengths then differ between cars (keys), so whales with an episode budget run
    different numbers of steps.
    """

    def __init__(self, horizon: int = 20, p_end: float = 0.2, obs_dim: int = 29):
        super().__init__(horizon, True, obs_dim)
        self.p_end = float(p_end)

    def step(self, key: jax.Array, state: ProbeState, action: jax.Array, params: ProbeParams):
        """Countdown step plus a random termination."""
        k_step, k_stop = jax.random.split(key)
        obs, st, r, term, trunc, info = super().step(k_step, state, action, params)
        stop = jax.random.uniform(k_stop) < self.p_end
        term = term | stop
        st = jax.tree_util.tree_map(lambda a, b: jnp.where(stop, a, b),
                                    ProbeState(jnp.int32(0), self._obs(jnp.int32(0))), st)
        return st.obs, st, r, term, trunc, info

    def __hash__(self) -> int:
        return hash((type(self), self.horizon, self.p_end, self.obs_dim))
