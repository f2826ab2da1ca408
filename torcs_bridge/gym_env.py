"""A gymnasium env on real TORCS: ``TorcsEnv`` (``Torcs-Aalborg-v0``, ``Torcs-Alpine1-v0``).

Observation, reward and episode rules are sim_track's (``sim_track.obs``,
``sim_track.rules``: ``rules="paper"`` ends an episode off the road, backwards or without
progress; ``rules="reference"`` only backwards, the barriers holding the car; truncated at
``max_steps``). Action: (steer, accel, brake) in
[-1, 1] x [0, 1] x [0, 1]; gears are shifted automatically by speed. One TORCS process per
episode; ``reset`` ends the current one and starts the next (its seed is accepted and
unused: TORCS starts on the grid and is deterministic).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from sim_track import obs as sobs
from sim_track import rules as srules
from sim_track.rules import EpisodeRules
from torcs_bridge.launcher import RaceConfig
from torcs_bridge.pool import DEFAULT_MAX_TIMEOUTS, TorcsPool, raw_obs


class TorcsEnv(gym.Env):
    """One car in real TORCS behind the gymnasium API.

    Args:
        track: installed track ("aalborg", "alpine-1", ...).
        max_steps: truncation step count (None: the rule set's, 10,000).
        mode: robot timing, "lockstep" or "scr".
        min_progress_kmh, no_progress_steps: the no-progress rule (None: the rule set's).
        rules: a rule-set name of ``sim_track.rules.RULE_SETS`` ("paper", "reference") or
            an EpisodeRules; the keywords above that are given replace its fields.
        offroad_ends: whether off the road ends the episode (None: the rule set's).
        max_timeouts: scr mode: client timeouts after which an episode is invalid (its
            info["invalid"], truncated); default the pool's.
        gear_down_margin_kmh: the gearbox's hysteresis (``sim_track.gearbox``; 0: none,
            gym_torcs' rule), as the JAX car's option of the same name.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        track: str = "aalborg",
        max_steps: int | None = None,
        mode: str = "lockstep",
        min_progress_kmh: float | None = None,
        no_progress_steps: int | None = None,
        prelaunch: bool = True,
        rules: str | EpisodeRules = "paper",
        offroad_ends: bool | None = None,
        max_timeouts: int = DEFAULT_MAX_TIMEOUTS,
        gear_down_margin_kmh: float = 0.0,
    ) -> None:
        self.track = track
        self.rules = srules.rules(rules, max_steps=max_steps, min_progress_kmh=min_progress_kmh,
                                  no_progress_steps=no_progress_steps,
                                  offroad_ends=offroad_ends)
        # finite bounds far outside anything a car on (or just off) the road reports
        self.observation_space = gym.spaces.Box(-1e3, 1e3, (sobs.OBS_DIM,), np.float32)
        self.action_space = gym.spaces.Box(sobs.ACTION_LOW, sobs.ACTION_HIGH, dtype=np.float32)
        self.pool = TorcsPool(1, race=RaceConfig(track=track, mode=mode), prelaunch=prelaunch,
                              max_timeouts=max_timeouts, gear_down_margin_kmh=gear_down_margin_kmh)
        self._needs_reset = True

    def reset(self, *, seed: int | None = None, options: dict | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start a new episode (a fresh TORCS race): (obs, info)."""
        super().reset(seed=seed)
        obs = raw_obs(self.pool.reset(self.track, self.rules))[0]
        self._needs_reset = False
        return obs, {"distance_raced": 0.0}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One 0.02 s step: (obs, reward, terminated, truncated, info)."""
        if self._needs_reset:
            raise RuntimeError("TorcsEnv.step: call reset() first (episode over)")
        out = self.pool.step(np.asarray(action, np.float64)[None], auto_reset=False)
        terminated, truncated = bool(out["terminated"][0]), bool(out["truncated"][0])
        self._needs_reset = terminated or truncated
        info = {k: out[k][0].item() for k in ("distance", "distance_raced", "off_track",
                                               "backwards", "no_progress", "fault", "invalid")}
        return out["obs"][0], float(out["reward"][0]), terminated, truncated, info

    def close(self) -> None:
        """End the TORCS processes."""
        self.pool.close()
