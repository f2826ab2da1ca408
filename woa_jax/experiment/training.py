"""Population trainings: the DDPGConfig of a run, the trainers and evaluators of its
backends (`Engine`), and one training run to the end in checkpointed chunks."""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

import ddpg_jax
from ddpg_jax.config import HP_NAMES
from ddpg_jax.evaluate import evaluate
from sim_track.env import flying_starts
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment import runtime
from woa_jax.experiment.backends import EnvFactory, car_options, env_rules, factory_for
from woa_jax.experiment.config import ExperimentConfig
from woa_jax.experiment.runstore import (
    RESULTS_FILE,
    STATE_FILE,
    atomic_write_bytes,
    load_npz,
    save_npz,
)

log = logging.getLogger(__name__)


class Interrupted(Exception):
    """The run was stopped (SIGINT) after writing a checkpoint; resume with --resume."""


def lane_group(cfg: ExperimentConfig) -> int | None:
    """DDPGConfig.lane_group of `cfg`: None (one batch of all whales) or whales per group."""
    if cfg.backend != "jaxsim":
        return None  # TORCS: one host call steps every instance
    if cfg.lane_group == 0:
        raise ValueError("lane_group 0 (auto) is resolved at the root: pass the config "
                         "through woa_jax.experiment.runtime.resolve first")
    return cfg.lane_group if cfg.lane_group > 0 else None


def restore_state(template: Any, path: Path) -> Any:
    """A training checkpoint onto ``template``, or an error that says why it does not fit."""
    try:
        return serialization.from_bytes(template, path.read_bytes())
    except (ValueError, KeyError, TypeError) as err:
        raise RuntimeError(
            f"{path}: this training checkpoint does not fit the current code's state (it was "
            "written by another version, e.g. before the car state gained wheel_angle on "
            "2026-12-17); resume it with the version that wrote it, or start a new run dir. "
            f"({type(err).__name__}: {str(err)[:200]})") from err


def ddpg_config(cfg: ExperimentConfig, max_batch: int):
    """The frozen DDPGConfig of a training under `cfg` (padded minibatch of `max_batch`)."""
    noise = dict(ddpg_jax.OU_LILLICRAP if cfg.noise == "lillicrap" else ddpg_jax.OU_TORCS,
                 noise={"annealed": "annealed", "none": "none"}.get(cfg.noise, "ou"),
                 explore_steps=cfg.explore_steps or None,
                 stochastic_brake=cfg.stochastic_brake, warmup_actions=cfg.warmup_actions,
                 brake_burst_rate=cfg.brake_burst_rate, reward_scale=cfg.reward_scale,
                 actor_preact_penalty=cfg.actor_preact_penalty, target_noise=cfg.target_noise,
                 twin_critics=bool(cfg.twin_critics), policy_delay=cfg.policy_delay,
                 n_step=cfg.n_step, pedal_head=bool(cfg.pedal_head),
                 final_init=cfgmod.final_init_value(cfg.final_init))
    if cfg.steer_theta >= 0:
        noise["ou_theta"] = (float(cfg.steer_theta), *noise["ou_theta"][1:])
    group = lane_group(cfg)
    buckets = (ddpg_jax.batch_ladder(int(max_batch), cfg.batch_bucket_step)
               if group == 1 and cfg.batch_bucket_step > 0 else None)
    kw: dict[str, Any] = dict(
        actor_hidden=tuple(cfg.actor_hidden),
        critic_hidden=tuple(cfg.critic_hidden),
        buffer_capacity=cfg.buffer_size,
        max_batch_size=int(max_batch),
        warmup_steps=cfg.warmup_steps,
        n_episodes=cfg.episodes if cfg.total_steps == 0 else None,
        total_steps=cfg.total_steps or None,
        max_episode_steps=cfg.max_steps,
        chunk_steps=cfg.chunk_steps,
        lane_group=group,
        batch_buckets=buckets,
        **noise,
    )
    kw.update({k: tuple(v) if isinstance(v, list) else v for k, v in cfg.ddpg.items()})
    return ddpg_jax.DDPGConfig(**kw)


class Engine:
    """Builds (and caches) the trainers and evaluators of one experiment config.

    Args:
      cfg: the experiment config (resolved here by `runtime.resolve`, a check when it
        already is: ``self.cfg`` is the resolved one).
      env_factory: (track, max_steps, n, purpose) -> (benv, env_params); default from
        cfg.backend (training) and cfg.resolved_validate_backend (validation).
      val_env_factory: the validation's factory (default as above).
    """

    def __init__(self, cfg: ExperimentConfig, env_factory: EnvFactory | None = None,
                 val_env_factory: EnvFactory | None = None):
        self.cfg = cfg = runtime.resolve(cfg)
        self.env_factory = env_factory or factory_for(cfg, cfg.backend)
        same = cfg.resolved_validate_backend == cfg.backend
        self.val_env_factory = val_env_factory or (
            env_factory if env_factory is not None and same
            else factory_for(cfg, cfg.resolved_validate_backend))
        self._trainers: dict[tuple, Any] = {}
        self._envs: list[Any] = []

    def _env(self, factory: EnvFactory, track: str, max_steps: int, n: int, purpose: str):
        random = {"train": self.cfg.random_start,
                  "validate": self.cfg.val_random_start}.get(purpose, False)
        extra = {"random_start": True} if random else {}
        if purpose == "train" and self.cfg.start_speed_kmh > 0:
            extra = flying_starts(self.cfg.start_speed_kmh)
        extra.update(car_options(self.cfg))  # the car's gearbox: the same for every purpose
        # the drive keeps the paper's rules: a lap counts only if the car never left the road
        if purpose != "drive" and (self.cfg.episode_rules != "paper"
                                   or self.cfg.no_progress_steps >= 0):
            extra.update(env_rules(self.cfg))  # (custom factories need not know rules)
        benv, params = factory(track, max_steps, n, purpose, **extra)
        self._envs.append(benv)
        return benv, params

    def close(self) -> None:
        """Close the envs that hold resources (TORCS processes)."""
        for benv in self._envs:
            close = getattr(benv, "close", None)
            if callable(close):
                close()
        self._envs.clear()

    def trainer(self, n: int, max_batch: int):
        """The population trainer for n whales on the training track (cached)."""
        k = (n, max_batch)
        if k not in self._trainers:
            benv, params = self._env(self.env_factory, self.cfg.train_track,
                                     self.cfg.max_steps, n, "train")
            self._trainers[k] = ddpg_jax.make_train(ddpg_config(self.cfg, max_batch), benv,
                                                    params)
        return self._trainers[k]

    def evaluate(self, key: jax.Array, trainer: Any, state: Any,
                 purpose: str = "validate") -> dict[str, np.ndarray]:
        """Greedy episodes of every lane of a trained state: arrays [n, episodes].

        purpose "validate": cfg.val_episodes on the validation track (the paper's
        validation); "drive": one episode from the start line of the training track under
        the paper's rules (does the agent lap the track it trained on without leaving the
        road?). Both on the validation backend, at most cfg.val_max_steps steps.
        """
        track, episodes = ((self.cfg.val_track, self.cfg.val_episodes) if purpose == "validate"
                           else (self.cfg.train_track, 1))
        benv, params = self._env(self.val_env_factory, track, self.cfg.val_max_steps,
                                 int(state.hp.actor_lr.shape[0]), purpose)
        # the policy training converged to: the actor plus what is left of the noise's mean
        out = evaluate(key, benv, params, state.learner.actor, trainer.config,
                       n_episodes=episodes, explore_eps=trainer.explore_eps(state))
        return _eval_to_numpy(out)


def _eval_to_numpy(out: Any) -> dict[str, np.ndarray]:
    d = out if isinstance(out, dict) else serialization.to_state_dict(out)
    d = {k: np.asarray(v) for k, v in d.items()}
    if "mean_reward_per_step" not in d:
        steps = np.maximum(d["episode_steps"], 1)
        d["mean_reward_per_step"] = d["episode_reward"] / steps
    return d


def hparams(values: dict[str, Any]) -> ddpg_jax.HParams:
    """HParams of a dict of per-whale arrays by hyperparameter name."""
    return ddpg_jax.HParams.create(*(np.asarray(values[n]) for n in HP_NAMES))


def _ignore(*_: Any) -> None:
    pass


@dataclasses.dataclass(frozen=True)
class Hooks:
    """What a running training reports to the experiment, which keeps the books.

    progress: each whale's fraction of its budget (f64 [n]); message: a line for the user;
    spent: seconds of training since the last report (the experiment's timing); stop: True
    when the run should stop after the current chunk (with a checkpoint).
    """

    progress: Callable[[np.ndarray], None] = _ignore
    message: Callable[[str], None] = _ignore
    spent: Callable[[float], None] = _ignore
    stop: Callable[[], bool] = lambda: False


def budget_fractions(cfg: ExperimentConfig, prog: dict[str, np.ndarray]) -> np.ndarray:
    """Each whale's fraction of its training budget from a trainer's ``progress``."""
    units = prog["steps"] if cfg.total_steps else prog["episodes"]
    budget = float(cfg.total_steps or cfg.episodes)
    return np.where(prog["finished"] | prog["diverged"], 1.0, np.minimum(units / budget, 1.0))


def train_to_end(trainer: Any, key: Any, hp: Any, work_dir: Path, cfg: ExperimentConfig,
                 keep_state: bool, hooks: Hooks = Hooks(), what: str = "training"
                 ) -> tuple[dict[str, np.ndarray], Any]:
    """Train a population to the end, resuming from work_dir; (results, final state).

    The state is checkpointed after a chunk every cfg.checkpoint_every_s seconds (and when
    hooks.stop() says so, then raising Interrupted); results.npz marks the training done.
    With keep_state the final state is kept (for validation), otherwise its checkpoint is
    deleted, and a done training returns (results, None) without building a state.
    """
    res_file, state_file = work_dir / RESULTS_FILE, work_dir / STATE_FILE
    if res_file.exists() and not keep_state:
        log.debug("training done before, its results reused: %s", res_file)
        return load_npz(res_file), None
    state = trainer.init(key, hp)
    if state_file.exists():
        state = restore_state(state, state_file)
    if res_file.exists():
        return load_npz(res_file), state
    t_last = time.monotonic()
    t_phase = t_last
    if not trainer.is_done(state) and getattr(trainer, "trace_count", {}).get("step", 1) == 0:
        hooks.message(f"compiling the {what.removesuffix('_s')} training program (once per "
                      "population shape in a process: seconds from the compile cache, a "
                      "minute or more without it) ...")
    while not trainer.is_done(state):
        state = trainer.run_chunk(state)
        hooks.progress(budget_fractions(cfg, trainer.progress(state)))
        now = time.monotonic()
        stop = hooks.stop()
        if stop or now - t_last >= cfg.checkpoint_every_s:
            atomic_write_bytes(state_file, serialization.to_bytes(state))
            log.debug("checkpoint written: %s", state_file)
            hooks.spent(now - t_phase)
            t_phase = t_last = now
        if stop:
            raise Interrupted(f"stopped during {what.removesuffix('_s')}; checkpoint in "
                              f"{work_dir}")
    results = trainer.results(state)
    if keep_state:
        atomic_write_bytes(state_file, serialization.to_bytes(state))
    save_npz(res_file, results)
    if not keep_state and state_file.exists():
        state_file.unlink()
    hooks.spent(time.monotonic() - t_phase)
    return results, state
