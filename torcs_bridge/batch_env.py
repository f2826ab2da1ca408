"""The batched functional env over N real TORCS cars: one ordered io_callback per call.

    benv, params = make_batch_env(track="aalborg", max_steps=1000, n=8)
    obs, state = benv.reset(keys, params)                            # obs f32[N, 29]
    obs, state, reward, terminated, truncated, info = benv.step(keys, state, actions, params)

The same interface as ``ddpg_jax.env_api.vmap_env(sim_track.env.SimTrackEnv())``, so the
DDPG population's jitted ``lax.scan`` / ``while_loop`` drives N TORCS processes in parallel.
Each reset is one ordered host call for all N cars (``torcs_bridge.host_call``: io_callback's
ordered IO effect; never pure_callback). A step is, by default, one call of the native step
(``torcs_bridge.native``: the UDP exchange, decoding and episode rules in C++, no Python)
followed, only when some car needs it (an episode ended, a fault, a late reply), by one
ordered host call of ``TorcsPool.finish_native``; without the native library, or with the
step mode ``direct`` or ``io_callback`` (``make_batch_env(step_mode=...)``, the experiment's
``torcs_step_mode``), every step is one host call of the Python pool.
``params`` is static (no array leaves): track name and episode rules are fixed at trace time,
so one env object can train on Aalborg and validate on Alpine-1 (each params value compiles
its own program). ``keys`` are accepted and unused: TORCS always starts on the grid and is
deterministic; exploration comes from the agent's noise.
"""

from __future__ import annotations

import functools
import warnings
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sim_track import obs as sobs
from sim_track import rules as srules
from sim_track.rules import BARRIER_TRACK_POS, EpisodeRules
from torcs_bridge import native, paths
from torcs_bridge.host_call import DIRECT_AVAILABLE, MODES, default_mode, host_call
from torcs_bridge.launcher import RaceConfig
from torcs_bridge.pool import PACKED_WIDTH, TorcsPool, raw_obs, unpack


@struct.dataclass
class TorcsParams:
    """Track and episode rules (``sim_track.rules.EpisodeRules``' fields), all static (part
    of the jit cache key)."""

    track: str = struct.field(pytree_node=False, default="aalborg")
    max_steps: int = struct.field(pytree_node=False, default=10_000)
    min_progress_kmh: float = struct.field(pytree_node=False, default=5.0)
    no_progress_steps: int = struct.field(pytree_node=False, default=100)
    offroad_ends: bool = struct.field(pytree_node=False, default=True)
    barrier_track_pos: float = struct.field(pytree_node=False, default=BARRIER_TRACK_POS)

    def rules(self) -> EpisodeRules:
        """The host-side rules."""
        return EpisodeRules(self.max_steps, self.min_progress_kmh, self.no_progress_steps,
                            self.offroad_ends, self.barrier_track_pos)


@struct.dataclass
class TorcsState:
    """What the host reports about each car's episode (the truth lives in the TORCS pool)."""

    t: jax.Array  # i32[N] steps in the episode
    no_progress: jax.Array  # i32[N] consecutive steps without progress
    distance: jax.Array  # f32[N] metres raced this episode


class TorcsBatchEnv:
    """N real TORCS cars behind one ordered io_callback (see the module docstring).

    Args:
        n: number of cars (whales).
        pool: the host pool (default: a new TorcsPool(n)).
        host_call_mode: "native" (the C++ step, Python only where needed), "direct" or
            "io_callback" (a Python host call per step, torcs_bridge.host_call); default
            ``default_step_mode()``, with a warning when that is not "native".
    """

    obs_dim = sobs.OBS_DIM
    action_dim = sobs.ACTION_DIM

    def __init__(self, n: int, pool: TorcsPool | None = None,
                 host_call_mode: str | None = None) -> None:
        self.n = int(n)
        self.host_call_mode = host_call_mode or default_step_mode()
        if host_call_mode is None and self.host_call_mode != "native":
            warnings.warn(f"torcs_bridge: the native TORCS step is not used "
                          f"({native.load_error()}); every step of this env goes through the "
                          f"slower Python host call ({self.host_call_mode!r})",
                          RuntimeWarning, stacklevel=2)
        if self.host_call_mode not in STEP_MODES:
            raise ValueError(f"host_call_mode: {self.host_call_mode!r}; allowed {STEP_MODES}")
        # the host calls of reset and of a native step's Python part
        self.python_mode = self.host_call_mode if self.host_call_mode != "native" \
            else "direct" if DIRECT_AVAILABLE else "io_callback"
        self.pool = pool or TorcsPool(self.n)
        if self.pool.n != self.n:
            raise ValueError(f"pool has {self.pool.n} cars, env wants {self.n}")
        if self.host_call_mode == "native":
            if not native.available():
                raise RuntimeError(f"host_call_mode 'native': {native.load_error()}")
            self.pool.use_native()
        self.calls = {"reset": 0, "step": 0, "finish_native": 0}

    def default_params(
        self,
        track: str = "aalborg",
        max_steps: int | None = None,
        min_progress_kmh: float | None = None,
        no_progress_steps: int | None = None,
        rules: str | EpisodeRules = "paper",
        offroad_ends: bool | None = None,
    ) -> TorcsParams:
        """Validated TorcsParams for an installed track.

        ``rules``: a rule-set name of ``sim_track.rules.RULE_SETS`` ("paper", "reference")
        or an EpisodeRules; ``max_steps`` and the other keywords given (not None) replace
        its fields (the sets' max_steps is 10,000).
        """
        tracks = paths.track_categories()
        if track not in tracks:
            raise ValueError(f"track: {track!r} is not installed; allowed {sorted(tracks)}")
        r = srules.rules(rules, max_steps=max_steps, min_progress_kmh=min_progress_kmh,
                         no_progress_steps=no_progress_steps, offroad_ends=offroad_ends)
        return TorcsParams(track, **{k: getattr(r, k) for k in srules.FIELDS})

    def _check_n(self, keys: jax.Array, what: str) -> None:
        if keys.shape[0] != self.n:
            raise ValueError(f"{what}: keys has {keys.shape[0]} rows but the env drives "
                             f"{self.n} TORCS cars (make_batch_env(n=...))")

    # ---- host functions (called by io_callback, in order) ----------------------------------
    def _host_reset(self, track: str, rules: EpisodeRules) -> np.ndarray:
        self.calls["reset"] += 1
        return self.pool.reset(track, rules)[:, : self.obs_dim].astype(np.float32)

    def _host_step(self, track: str, rules: EpisodeRules, actions: np.ndarray) -> np.ndarray:
        self.calls["step"] += 1
        if self.pool.track != track or self.pool.rules != rules:
            raise RuntimeError(f"TorcsBatchEnv.step with params for {track!r} after a reset "
                               f"for {self.pool.track!r}: call reset with the same params")
        # one f32 array [N, PACKED_WIDTH]: a single host-to-device transfer
        return self.pool.step_packed(actions)

    def _host_finish(self, track: str, rules: EpisodeRules, rows: np.ndarray,
                     status: np.ndarray, actions: np.ndarray) -> np.ndarray:
        self.calls["finish_native"] += 1
        if self.pool.track != track or self.pool.rules != rules:
            raise RuntimeError(f"TorcsBatchEnv.step with params for {track!r} after a reset "
                               f"for {self.pool.track!r}: call reset with the same params")
        return self.pool.finish_native(rows, status, actions)

    # ---- the env API -----------------------------------------------------------------------
    def reset(self, keys: jax.Array, params: TorcsParams) -> tuple[jax.Array, TorcsState]:
        """Start N episodes on params.track: (obs f32[N, 29], state)."""
        self._check_n(keys, "reset")
        n = self.n
        core = host_call(
            functools.partial(self._host_reset, params.track, params.rules()),
            jax.ShapeDtypeStruct((n, self.obs_dim), jnp.float32),
            mode=self.python_mode,
        )
        obs = raw_obs(core, jnp)  # scaled as step's observations are, bit for bit
        z = jnp.zeros((n,), jnp.int32)
        return obs, TorcsState(t=z, no_progress=z, distance=jnp.zeros((n,), jnp.float32))

    def step(
        self, keys: jax.Array, state: TorcsState, actions: jax.Array, params: TorcsParams
    ) -> tuple[jax.Array, TorcsState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
        """Step the N cars with auto-reset; see ddpg_jax.env_api and the module docstring."""
        self._check_n(keys, "step")
        shape = jax.ShapeDtypeStruct((self.n, PACKED_WIDTH), jnp.float32)
        actions = jnp.asarray(actions, jnp.float32)
        if self.host_call_mode == "native":
            rules = params.rules()
            rows, status = native.step(self.pool.native.handle,
                                       self.pool.native_config(params.track, rules),
                                       PACKED_WIDTH, actions, state.t)
            finish = functools.partial(self._host_finish, params.track, rules)
            packed = jax.lax.cond(
                jnp.any(status != 0),
                lambda: host_call(finish, shape, rows, status, actions, mode=self.python_mode),
                lambda: rows)
        else:
            packed = host_call(functools.partial(self._host_step, params.track, params.rules()),
                               shape, actions, mode=self.host_call_mode)
        out = unpack(packed, jnp)
        info = {k: out[k] for k in ("terminal_obs", "distance", "distance_raced", "off_track",
                                    "backwards", "no_progress", "fault", "invalid")}
        done = out["terminated"] | out["truncated"]
        new_state = TorcsState(t=out["t"], no_progress=out["no_progress_count"],
                               distance=jnp.where(done, 0.0, out["distance_raced"]))
        return (out["obs"], new_state, out["reward"], out["terminated"], out["truncated"],
                info)

    def close(self) -> None:
        """End all TORCS processes of this env."""
        self.pool.close()

    def __repr__(self) -> str:
        return (f"TorcsBatchEnv(n={self.n}, mode={self.pool.race.mode!r}, "
                f"host_call={self.host_call_mode!r})")


STEP_MODES = ("native", *MODES)


def default_step_mode() -> str:
    """"native" when built, else host_call's default ("direct" or "io_callback")."""
    return "native" if native.available() else default_mode()


_ENVS: dict[tuple, TorcsBatchEnv] = {}


def make_batch_env(
    track: str = "aalborg",
    max_steps: int | None = None,
    n: int = 1,
    purpose: str = "train",
    mode: str = "lockstep",
    prelaunch: bool = True,
    gear_down_margin_kmh: float = 0.0,
    step_mode: str | None = None,
    **rules: Any,
) -> tuple[TorcsBatchEnv, TorcsParams]:
    """The batched TORCS env and its params: (benv, params).

    One env (one pool of TORCS processes) is kept per (n, purpose, mode, prelaunch, gearbox
    hysteresis, step mode), so repeated calls, e.g. once per WOA iteration, reuse the
    processes; give training and validation different ``purpose`` values so that they never
    share a pool.

    Args:
        track: installed track name ("aalborg", "alpine-1", ...).
        max_steps: truncation step count (None: the rule set's, 10,000).
        n: number of cars (whales).
        purpose: pool key, e.g. "train" or "validate".
        mode: robot timing, "lockstep" (reproducible) or "scr" (SCR-compatible).
        prelaunch: keep a spare TORCS process per car started ahead.
        gear_down_margin_kmh: the gearbox's hysteresis (``sim_track.gearbox``; 0: none).
        step_mode: "native" | "direct" | "io_callback" (``TorcsBatchEnv``'s host_call_mode;
            None: ``default_step_mode()``).
        **rules: ``rules`` (a rule-set name of ``sim_track.rules.RULE_SETS``, default
            "paper", or an EpisodeRules) and field overrides (min_progress_kmh,
            no_progress_steps, offroad_ends); see ``TorcsBatchEnv.default_params``.
    """
    check_installed()
    key = (int(n), purpose, mode, bool(prelaunch), float(gear_down_margin_kmh), step_mode)
    env = _ENVS.get(key)
    if env is None or env.pool._closed:
        # lockstep deadline 300 s: a paused training (validation in between) keeps its cars
        race = RaceConfig(track=track, mode=mode, step_ms=300_000 if mode == "lockstep" else None)
        env = TorcsBatchEnv(n, TorcsPool(n, race=race, prelaunch=prelaunch,
                                         gear_down_margin_kmh=gear_down_margin_kmh),
                            host_call_mode=step_mode)
        _ENVS[key] = env
    return env, env.default_params(track=track, max_steps=max_steps, **rules)


def pool_stats() -> dict[str, dict[str, int]]:
    """The counters (PoolStats) of every pool make_batch_env made in this process, keyed
    "<purpose>, n=<cars>, <mode>": episodes, launches, faults, retries, cut and invalid
    episodes."""
    return {f"{purpose}, n={n}, {mode}": env.pool.stats.as_dict()
            for (n, purpose, mode, *_), env in _ENVS.items()}


def check_installed() -> None:
    """Raise RuntimeError naming the cause and the fix when TORCS or the robot is missing,
    or an installed file is not the verified build (paths.install_problem)."""
    problem = paths.install_problem()
    if problem is not None:
        raise RuntimeError(f"{problem}: run python -m torcs_bridge.install")
