"""The env backends: the pure-JAX car (jaxsim) and real TORCS (torcs), as factories of
batched envs, and the env options a run's config implies."""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import torcs_bridge
from ddpg_jax.env_api import vmap_env
from sim_track.env import JAX_CAR_OPTIONS, SimTrackEnv
from sim_track.tracks import load_track
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment.config import ExperimentConfig

EnvFactory = Callable[[str, int, int, str], tuple[Any, Any]]


def jaxsim_env(track: str, max_steps: int, n: int, purpose: str,
               random_start: bool = False, **rules: Any) -> tuple[Any, Any]:
    """The pure-JAX car (sim_track), batched with vmap: (benv, env_params).

    random_start: draw each episode's start from 64 points spread along the track
    (default: the start line, as TORCS's practice race). rules: ``rules`` (a set of
    sim_track.rules) and field overrides.
    """
    env = SimTrackEnv()
    return vmap_env(env), env.default_params(track=track, max_steps=max_steps,
                                             random_start=random_start, **rules)


def torcs_env(track: str, max_steps: int, n: int, purpose: str,
              step_mode: str | None = None, **rules: Any) -> tuple[Any, Any]:
    """Real TORCS (torcs_bridge): n instances stepped as one batch: (benv, env_params); the
    JAX car's own options (``sim_track.env.JAX_CAR_OPTIONS``) do not apply to it.
    step_mode: how a step is called (native | direct | io_callback; None: the bridge's)."""
    rules = {k: v for k, v in rules.items() if k not in JAX_CAR_OPTIONS}
    return torcs_bridge.make_batch_env(track=track, max_steps=max_steps, n=n, purpose=purpose,
                                       step_mode=step_mode, **rules)


def track_lengths(cfg: ExperimentConfig) -> dict[str, float]:
    """Lap lengths (m) of the training and validation tracks (for "drove" in laps)."""
    out = {}
    for name in (cfg.train_track, cfg.val_track):
        try:
            out[name] = float(load_track(name).length)
        except Exception:  # noqa: BLE001  (a track file the parser cannot read: no laps)
            pass
    return out


def car_options(cfg: ExperimentConfig) -> dict[str, Any]:
    """The env factories' car keywords of `cfg` (none at the defaults): every env of a run
    gets them (TORCS drops the JAX car's own), and the saved agents record them."""
    m = cfg.gear_down_margin_kmh
    return ({"gear_down_margin_kmh": m} if m else {}) | (
        {} if cfg.jax_car == "kinematic" else {cfg.jax_car: True}) | (
        {"walls": True} if cfg.walls else {})


def env_rules(cfg: ExperimentConfig) -> dict[str, Any]:
    """The env factories' episode-rule arguments of `cfg` (sim_track.rules)."""
    out: dict[str, Any] = {"rules": cfg.episode_rules}
    if cfg.no_progress_steps >= 0:
        out["no_progress_steps"] = cfg.no_progress_steps
    return out


ENV_FACTORIES: dict[str, EnvFactory] = {"jaxsim": jaxsim_env, "torcs": torcs_env}


def factory_for(cfg: ExperimentConfig, backend: str) -> EnvFactory:
    """The factory of `backend` with cfg's runtime choices bound (TORCS: its step mode)."""
    if backend == "torcs" and cfg.torcs_step_mode:
        return functools.partial(torcs_env, step_mode=cfg.torcs_step_mode)
    return ENV_FACTORIES[backend]


def check_backend(name: str) -> None:
    """Fail before training when a backend cannot run here (naming the fix)."""
    if name != "torcs":
        return
    try:
        torcs_bridge.check_installed()
    except Exception as err:
        raise cfgmod.ConfigError(
            f"option 'backend': TORCS or the project's robot is not installed ({err}); "
            "run `python -m torcs_bridge.install` first, or use --backend jaxsim"
        ) from err
