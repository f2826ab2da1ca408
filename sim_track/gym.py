"""Gymnasium wrapper of the JAX env: ``SimTrack-Aalborg-v0`` and ``SimTrack-Alpine1-v0``.

    import gymnasium, sim_track.gym
    env = gymnasium.make("SimTrack-Aalborg-v0")

Registered on import of this module. One car, NumPy in and out, the jitted JAX step inside.
Keyword arguments go to ``SimTrackEnv.default_params``, e.g. ``rules="reference"`` (the
episode rule sets of ``sim_track.rules``; default "paper") or ``max_steps``.
Unlike the functional env it does not auto-reset: after ``terminated`` or ``truncated``
call ``reset()``. ``render_mode="rgb_array"`` draws the track and the episode's trajectory.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces

from sim_track import obs as obs_lib
from sim_track.env import SimTrackEnv

# Finite bounds that every scaled observation stays within (angle/pi, track/200 in
# [-0.005, 1], trackPos a step past +/-1 at most, speeds/300, wheel spin/100, rpm/10000).
OBS_HIGH = np.array([1.0] + [1.0] * obs_lib.N_RANGEFINDERS + [100.0, 2.0, 2.0, 2.0]
                    + [10.0] * 4 + [2.0], dtype=np.float32)


class SimTrackGymEnv(gymnasium.Env):
    """A gymnasium.Env over ``sim_track.env.SimTrackEnv`` (kwargs go to default_params,
    ``rules=`` included)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, track: str = "aalborg", render_mode: str | None = None,
                 **params_kwargs: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: {render_mode!r}; allowed: None, 'rgb_array'")
        self.render_mode = render_mode
        self._env = SimTrackEnv()
        self._params = self._env.default_params(track, **params_kwargs)
        self._reset = jax.jit(self._env.reset)
        self._step = jax.jit(self._env.step)
        self.observation_space = spaces.Box(-OBS_HIGH, OBS_HIGH, dtype=np.float32)
        self.action_space = spaces.Box(obs_lib.ACTION_LOW, obs_lib.ACTION_HIGH,
                                       dtype=np.float32)
        self._state = None
        self._key = jax.random.key(0)
        self._trail: list[tuple[float, float, float]] = []

    def _next_key(self) -> jax.Array:
        self._key, sub = jax.random.split(self._key)
        return sub

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict]:
        """Start an episode (seeded from ``np_random``)."""
        super().reset(seed=seed)
        self._key = jax.random.key(int(self.np_random.integers(0, 2**31 - 1)))
        obs, self._state = self._reset(self._next_key(), self._params)
        self._trail = [self._pose()]
        return np.asarray(obs, np.float32), {}

    def _pose(self) -> tuple[float, float, float]:
        c = self._state.car
        return float(c.x), float(c.y), float(c.u) * 3.6

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One 0.02 s step; returns the pre-reset observation at the end of an episode."""
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        act = jnp.asarray(np.asarray(action, np.float32).reshape(obs_lib.ACTION_DIM))
        prev = self._state
        _, self._state, rew, term, trunc, info = self._step(self._next_key(), prev, act,
                                                            self._params)
        obs = np.asarray(info["terminal_obs"], np.float32)
        self._trail.append((float(prev.car.x), float(prev.car.y), float(obs[21]) * 300.0))
        out = {"distance": float(info["distance"]),
               "distance_raced": float(info["distance_raced"])}
        return obs, float(rew), bool(term), bool(trunc), out

    def render(self) -> np.ndarray | None:
        """The track and this episode's trajectory as an RGB array (``rgb_array`` mode)."""
        if self.render_mode != "rgb_array":
            return None
        import matplotlib.image as mpimg

        from sim_track.render import render

        trail = np.asarray(self._trail, np.float64)
        with tempfile.TemporaryDirectory() as tmp:
            png = render(self._params.track, Path(tmp) / "frame.png", trail[:, :2],
                         trail[:, 2], dpi=60)
            img = mpimg.imread(png)
        return (img[..., :3] * 255).astype(np.uint8)


def register() -> None:
    """Register the SimTrack gymnasium ids (idempotent)."""
    for env_id, track in (("SimTrack-Aalborg-v0", "aalborg"),
                          ("SimTrack-Alpine1-v0", "alpine-1")):
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point="sim_track.gym:SimTrackGymEnv",
                               kwargs={"track": track})


register()
