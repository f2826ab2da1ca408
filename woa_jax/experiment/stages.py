"""The paper's protocol (Sections 4.3 and 5) as a notebook-level API.

    from woa_jax import experiment, config
    cfg = config.resolve("smoke")
    result = experiment.run_experiment(cfg, run_dir="runs/demo")

or, to use the ready-made DDPG fitness with `optimize` directly:

    exp = experiment.Experiment(cfg, run_dir="runs/demo")
    res = optimize(exp.fitness, space.preset("wide"), n_whales=4, n_iterations=2, seed=0)

Stages, each resumable from the run directory:

1. search: WOA over the five hyperparameters; a whale's fitness is its accumulated training
   reward on the training track (Algorithm 3); each iteration's whales train as one jitted
   program (`ddpg_jax.make_train`), in chunks that are checkpointed atomically;
2. final: the best whale's and the reference (Lillicrap) hyperparameters each train fresh
   agents over `n_seeds` seeds, as one population of 2 x n_seeds lanes; seed s of both sets
   uses the same key (common random numbers);
3. validation: every final agent is evaluated greedily on the validation track for
   `val_episodes` episodes of at most `val_max_steps` steps;
4. report: tables, figures, records and report.md (`woa_jax.report`, `woa_jax.plots`).

Resume: every finished training's results are kept under ``evals/<id>`` (the id hashes the
training's key and hyperparameters), and unfinished ones keep their last chunk's state, so a
killed run redoes at most one checkpoint interval of work and ends bitwise equal (CPU) to an
uninterrupted one.
"""

from __future__ import annotations

import hashlib
import io
import os
import platform
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

from woa_jax import config as cfgmod
from woa_jax import plots, report
from woa_jax.config import ExperimentConfig
from woa_jax.progress import RunProgress
from woa_jax.report import HP_NAMES, REFERENCE_HP
from woa_jax.rundir import atomic_write_bytes, atomic_write_json, read_json

CONFIG_FILE = "config.toml"
SEARCH_FILE = "search.json"
FINAL_FILE = "final.json"
AGENTS_FILE = "agents.agent.msgpack"  # under final/: ddpg_jax.checkpoint.save_agent
RESULT_FILE = "result.json"
TIMING_FILE = "timing.json"


class Interrupted(Exception):
    """The run was stopped (SIGINT) after writing a checkpoint; resume with --resume."""


# ------------------------------------------------------------------------------------------
# env backends and trainers
# ------------------------------------------------------------------------------------------

EnvFactory = Callable[[str, int, int, str], tuple[Any, Any]]


def jaxsim_env(track: str, max_steps: int, n: int, purpose: str,
               random_start: bool = False, **rules: Any) -> tuple[Any, Any]:
    """The pure-JAX car (sim_track), batched with vmap: (benv, env_params).

    random_start: draw each episode's start from 64 points spread along the track
    (default: the start line, as TORCS's practice race). rules: ``rules`` (a set of
    sim_track.rules) and field overrides.
    """
    from ddpg_jax.env_api import vmap_env
    from sim_track.env import SimTrackEnv

    env = SimTrackEnv()
    return vmap_env(env), env.default_params(track=track, max_steps=max_steps,
                                             random_start=random_start, **rules)


def torcs_env(track: str, max_steps: int, n: int, purpose: str, **rules: Any
              ) -> tuple[Any, Any]:
    """Real TORCS (torcs_bridge): n instances stepped as one batch: (benv, env_params)."""
    import torcs_bridge

    return torcs_bridge.make_batch_env(track=track, max_steps=max_steps, n=n, purpose=purpose,
                                       **rules)


def track_lengths(cfg: ExperimentConfig) -> dict[str, float]:
    """Lap lengths (m) of the training and validation tracks (for "drove" in laps)."""
    from sim_track.tracks import load_track

    out = {}
    for name in (cfg.train_track, cfg.val_track):
        try:
            out[name] = float(load_track(name).length)
        except Exception:  # noqa: BLE001  (a track file the parser cannot read: no laps)
            pass
    return out


def car_options(cfg: ExperimentConfig) -> dict[str, Any]:
    """The env factories' car keywords of `cfg` (none at the defaults): every env of a run
    gets them, and the saved agents record them."""
    m = cfg.gear_down_margin_kmh
    return {"gear_down_margin_kmh": m} if m else {}


def env_rules(cfg: ExperimentConfig) -> dict[str, Any]:
    """The env factories' episode-rule arguments of `cfg` (sim_track.rules)."""
    out: dict[str, Any] = {"rules": cfg.episode_rules}
    if cfg.no_progress_steps >= 0:
        out["no_progress_steps"] = cfg.no_progress_steps
    return out


ENV_FACTORIES: dict[str, EnvFactory] = {"jaxsim": jaxsim_env, "torcs": torcs_env}


def check_backend(name: str) -> None:
    """Fail before training when a backend cannot run here (naming the fix)."""
    if name != "torcs":
        return
    try:
        import torcs_bridge
    except ImportError as err:
        raise cfgmod.ConfigError(f"option 'backend': torcs needs torcs_bridge ({err})") from err
    try:
        torcs_bridge.check_installed()
    except Exception as err:
        raise cfgmod.ConfigError(
            f"option 'backend': TORCS or the project's robot is not installed ({err}); "
            "run `python -m torcs_bridge.install` first, or use --backend jaxsim"
        ) from err


def lane_group(cfg: ExperimentConfig) -> int | None:
    """DDPGConfig.lane_group of `cfg`: None (one batch of all whales) or whales per group."""
    if cfg.backend != "jaxsim":
        return None  # TORCS: one host call steps every instance
    if cfg.lane_group:
        return cfg.lane_group if cfg.lane_group > 0 else None
    return 1 if jax.default_backend() == "cpu" else None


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
    import ddpg_jax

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
      cfg: the experiment config.
      env_factory: (track, max_steps, n, purpose) -> (benv, env_params); default from
        cfg.backend (training) and cfg.resolved_validate_backend (validation).
      val_env_factory: the validation's factory (default as above).
    """

    def __init__(self, cfg: ExperimentConfig, env_factory: EnvFactory | None = None,
                 val_env_factory: EnvFactory | None = None):
        self.cfg = cfg
        self.env_factory = env_factory or ENV_FACTORIES[cfg.backend]
        same = cfg.resolved_validate_backend == cfg.backend
        self.val_env_factory = val_env_factory or (
            env_factory if env_factory is not None and same
            else ENV_FACTORIES[cfg.resolved_validate_backend])
        self._trainers: dict[tuple, Any] = {}
        self._envs: list[Any] = []

    def _env(self, factory: EnvFactory, track: str, max_steps: int, n: int, purpose: str):
        random = {"train": self.cfg.random_start,
                  "validate": self.cfg.val_random_start}.get(purpose, False)
        extra = {"random_start": True} if random else {}
        if purpose == "train" and self.cfg.start_speed_kmh > 0:
            from sim_track.env import flying_starts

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
            import ddpg_jax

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
        from ddpg_jax.evaluate import evaluate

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


# ------------------------------------------------------------------------------------------
# small helpers
# ------------------------------------------------------------------------------------------


def key_bytes(key: Any) -> bytes:
    """The raw bits of a PRNG key (typed or raw uint32)."""
    k = jax.numpy.asarray(key) if not isinstance(key, jax.Array) else key
    if jax.numpy.issubdtype(k.dtype, jax.dtypes.prng_key):
        k = jax.random.key_data(k)
    return np.asarray(k).tobytes()


def eval_id(key: Any, values: dict[str, np.ndarray]) -> str:
    """A stable id of one population training: hash of its key and hyperparameters."""
    h = hashlib.sha256(key_bytes(key))
    for n in HP_NAMES:
        h.update(n.encode())
        h.update(np.ascontiguousarray(values[n]).tobytes())
    return h.hexdigest()[:16]


def _npz_bytes(d: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in d.items()})
    return buf.getvalue()


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _hparams(values: dict[str, Any]):
    import ddpg_jax

    return ddpg_jax.HParams.create(*(np.asarray(values[n]) for n in HP_NAMES))


def _loadavg() -> str:
    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return ""


def machine_info() -> dict[str, str]:
    """Versions and machine for the report."""
    import flax
    import optax

    try:
        here = Path(__file__).parent
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5, cwd=here).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, cwd=here).stdout
        if commit and dirty.strip():
            commit += " (with uncommitted changes)"
    except Exception:  # noqa: BLE001
        commit = ""
    load = _loadavg()
    return {
        "python": sys.version.split()[0], "jax": jax.__version__, "flax": flax.__version__,
        "optax": optax.__version__, "numpy": np.__version__,
        "jax devices": ", ".join(str(d) for d in jax.devices()),
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "cpu count": str(os.cpu_count()), "load average at start (1/5/15 min)": load,
        "git commit": commit or "unknown",
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
    }


# ------------------------------------------------------------------------------------------
# the experiment
# ------------------------------------------------------------------------------------------


class Experiment:
    """The protocol over one run directory; every stage resumes from what is on disk.

    Args:
      cfg: the validated experiment config.
      run_dir: where checkpoints and artefacts go (default cfg.run_dir).
      engine: trainers/evaluators (default: ddpg_jax on cfg's backends).
      progress: a RunProgress (default: built from cfg.progress).
      command: the command line, for the report.
      executor: where the search's trainings run (`woa_jax.executors`; default local: one
        population program per iteration in this process).
    """

    def __init__(self, cfg: ExperimentConfig, run_dir: str | os.PathLike | None = None,
                 engine: Engine | None = None, progress: RunProgress | None = None,
                 command: str = "", executor: Any = None):
        from woa_jax.executors import LocalExecutor

        self.cfg = cfg
        self.run_dir = Path(run_dir or cfg.run_dir or default_run_dir(cfg))
        self.engine = engine or Engine(cfg)
        self.executor = executor or LocalExecutor()
        self.space = _space(cfg)
        b = cfgmod.budget(cfg)
        self.progress = progress or RunProgress(b["trainings"], enabled=cfg.progress)
        self.command = command
        self.stop_requested = False
        self.root_key = jax.random.key(cfg.seed)
        self._last_eval: tuple[str, dict, dict] | None = None
        self._timing = self._load_timing()
        self._created = time.monotonic()  # the session's start (calibration included)
        self._machine = machine_info()  # at the start: the code that ran

    # ---- run directory ------------------------------------------------------------------
    def prepare(self, resume: bool = False) -> None:
        """Create the run dir and write config.toml, or check it against the stored one.

        Raises:
          ConfigError: unwritable run dir, a non-empty dir without --resume, or a resume
            whose config differs (naming the differing keys).
        """
        prepare_run_dir(self.run_dir, self.cfg, resume)

    def _load_timing(self) -> dict[str, float]:
        p = self.run_dir / TIMING_FILE
        return read_json(p) if p.exists() else {}

    def _add_time(self, phase: str, seconds: float) -> None:
        self._timing[phase] = self._timing.get(phase, 0.0) + seconds
        atomic_write_json(self.run_dir / TIMING_FILE, self._timing)

    # ---- one population training, chunked and checkpointed ------------------------------
    def train(self, trainer: Any, key: Any, hp: Any, work_dir: Path, keep_state: bool,
              phase: str) -> tuple[dict[str, np.ndarray], Any]:
        """Train a population to the end, resuming from work_dir; (results, final state).

        The state is checkpointed after a chunk every cfg.checkpoint_every_s seconds (and on
        SIGINT); results.npz marks the training done. With keep_state the final state is kept
        (for validation), otherwise its checkpoint is deleted.
        """
        res_file, state_file = work_dir / "results.npz", work_dir / "state.msgpack"
        if res_file.exists() and not keep_state:
            self.progress.add_done(hp.n)
            return _load_npz(res_file), None
        state = trainer.init(key, hp)
        if state_file.exists():
            state = restore_state(state, state_file)
        if res_file.exists():
            self.progress.add_done(hp.n)
            return _load_npz(res_file), state
        t_last = time.monotonic()
        t_phase = t_last
        budget = float(self.cfg.total_steps or self.cfg.episodes)
        while not trainer.is_done(state):
            state = trainer.run_chunk(state)
            prog = trainer.progress(state)
            units = prog["steps"] if self.cfg.total_steps else prog["episodes"]
            frac = np.where(prog["finished"] | prog["diverged"], 1.0,
                            np.minimum(units / budget, 1.0))
            self.progress.update(frac)
            now = time.monotonic()
            if self.stop_requested or now - t_last >= self.cfg.checkpoint_every_s:
                atomic_write_bytes(state_file, serialization.to_bytes(state))
                self._add_time(phase, now - t_phase)
                t_phase = t_last = now
            if self.stop_requested:
                raise Interrupted(f"stopped during {phase}; checkpoint in {work_dir}")
        results = trainer.results(state)
        if keep_state:
            atomic_write_bytes(state_file, serialization.to_bytes(state))
        atomic_write_bytes(res_file, _npz_bytes(results))
        if not keep_state and state_file.exists():
            state_file.unlink()
        self._add_time(phase, time.monotonic() - t_phase)
        self.progress.add_done(hp.n)
        return results, state

    # ---- stage 1: the WOA search --------------------------------------------------------
    def fitness(self, key: Any, values: dict[str, np.ndarray]) -> np.ndarray:
        """Host fitness for `optimize`: train the whales, return accumulated rewards [N]."""
        return self.executor.fitness(self, key, values)

    def train_whales(self, key: Any, values: dict[str, np.ndarray]) -> np.ndarray:
        """The local executor's fitness: the whales as one population program in this process."""
        n = int(np.asarray(values[HP_NAMES[0]]).shape[0])
        trainer = self.engine.trainer(n, self._search_max_batch())
        eid = eval_id(key, values)
        res, _ = self.train(trainer, key, _hparams(values), self.run_dir / "evals" / eid,
                            keep_state=False, phase="search_s")
        self._last_eval = (eid, values, res)
        return np.asarray(res["fitness"], np.float64)

    def _search_max_batch(self) -> int:
        return int(max(self.space.dims["batch_size"].hi, REFERENCE_HP["batch_size"]))

    def on_iteration(self, iteration: int, values: Any, fitness: Any, state: Any) -> None:
        """Write the iteration's whale records (before the optimiser checkpoints)."""
        if self._last_eval is None:
            return
        eid, vals, res = self._last_eval
        recs = records_from_results(int(iteration), eid, vals, res)
        atomic_write_json(self.run_dir / "records" / f"iter_{int(iteration):03d}.json", recs)
        best = max((r["fitness"] for r in self.all_records()), default=float("nan"))
        self.progress.set_best(best)

    def all_records(self) -> list[dict[str, Any]]:
        """Every whale record written so far, in (iteration, whale) order."""
        recs: list[dict[str, Any]] = []
        for p in sorted((self.run_dir / "records").glob("iter_*.json")):
            recs += read_json(p)
        return recs

    def search(self) -> dict[str, Any]:
        """Stage 1: the WOA search (resumed from its checkpoints); the search summary."""
        path = self.run_dir / SEARCH_FILE
        if path.exists():
            return read_json(path)
        from woa_jax.optimize import optimize

        self.progress.phase(f"search ({self.cfg.optimizer}: {self.cfg.n_whales} trainings x "
                            f"{self.cfg.n_iterations} iterations)")
        result = optimize(
            self.fitness, self.space, n_whales=self.cfg.n_whales,
            n_iterations=self.cfg.n_iterations, seed=self.cfg.seed, maximize=True,
            backend="host", fitness_with_key=True, run_dir=str(self.run_dir / "woa"),
            on_iteration=self.on_iteration, optimizer=self.cfg.optimizer)
        summary = search_summary(result, self.all_records(), self.space)
        atomic_write_json(path, summary)
        return summary

    # ---- stages 2 and 3: final trainings and validation ---------------------------------
    def final(self, search: dict[str, Any]) -> dict[str, Any]:
        """Stages 2-3: train best and reference over n_seeds (one population), validate."""
        path = self.run_dir / FINAL_FILE
        if path.exists():
            return read_json(path)
        s = self.cfg.n_seeds
        best = {n: search["best_values"][n] for n in HP_NAMES}
        values = {n: np.asarray([best[n]] * s + [REFERENCE_HP[n]] * s,
                                np.int32 if n == "batch_size" else np.float32)
                  for n in HP_NAMES}
        seed_keys = final_keys(self.cfg.seed, s)
        keys = jax.random.key_data(jax.numpy.concatenate([seed_keys, seed_keys]))
        # a population of the search's size reuses its compiled trainer (same padded batch)
        max_batch = (self._search_max_batch() if 2 * s == self.cfg.n_whales
                     else int(max(values["batch_size"])))
        trainer = self.engine.trainer(2 * s, max_batch)
        self.progress.phase(f"final trainings (optimised and reference x {s} seeds)")
        res, state = self.train(trainer, keys, _hparams(values), self.run_dir / "final",
                                keep_state=True, phase="final_s")
        self.progress.phase("validation")
        t0 = time.monotonic()
        val = self.engine.evaluate(jax.random.fold_in(self.root_key, 2), trainer, state)
        drive = self.engine.evaluate(jax.random.fold_in(self.root_key, 3), trainer, state,
                                     purpose="drive")
        self._add_time("validation_s", time.monotonic() - t0)
        out = final_summary(values, res, val, s, drive)
        atomic_write_json(path, out)
        state_file = self.run_dir / "final" / "state.msgpack"
        if state_file.exists():
            self._save_agents(state, trainer.config)
        return out

    def _save_agents(self, state: Any, config: Any) -> None:
        """Keep the trained final agents for later use: the actors' parameters, and the
        agents with their config (``final/agents.agent.msgpack``, lanes: optimised seeds,
        then reference seeds), which ``python -m benchmarks.agent_transfer`` drives."""
        from ddpg_jax.checkpoint import agent_from_state, agent_to_bytes

        final = self.run_dir / "final"
        atomic_write_bytes(final / "actors.msgpack", serialization.to_bytes(state.learner.actor))
        atomic_write_bytes(final / AGENTS_FILE, agent_to_bytes(
            agent_from_state(state, config, car_options(self.cfg))))
        (final / "state.msgpack").unlink()

    # ---- stage 4: everything together ---------------------------------------------------
    def run(self) -> dict[str, Any]:
        """All stages; writes result.json, tables, figures and report.md; returns the result."""
        try:
            with self.progress:
                search = self.search()
                final = self.final(search)
        finally:
            self.engine.close()
            self.executor.close()
        result = {
            "command": self.command or "python -m woa_jax.run",
            "config": self.cfg.to_dict(),
            "budget": cfgmod.budget(self.cfg),
            "search": search,
            "records": self.all_records(),
            "final": final,
            "seeds": seeds_info(self.cfg),
            "track_lengths_m": track_lengths(self.cfg),
            "timing": self._timing_summary(time.monotonic() - self._created),
            "machine": {**self._machine,
                        "load average at report (1/5/15 min)": _loadavg()},
        }
        if "torcs" in (self.cfg.backend, self.cfg.resolved_validate_backend):
            import torcs_bridge

            # this process only: with the Ray executor the training pools live on the workers
            result["torcs_pools"] = torcs_bridge.pool_stats()
        write_artefacts(self.run_dir, result)
        return result

    def _timing_summary(self, session_s: float) -> dict[str, float]:
        t = dict(self._timing)
        t["total_s"] = sum(t.get(k, 0.0) for k in ("search_s", "final_s", "validation_s"))
        t["last_session_s"] = session_s
        return t


def calibrate(exp: Experiment) -> dict[str, float]:
    """Time the search's trainer: compile, then one chunk past the warm-up.

    Uses the reference hyperparameters for every whale, with batch sizes spread evenly over
    the search space's range (a whale costs what its own batch costs, see
    ``batch_bucket_step``: this is a drawn population's expected cost), and its own key, so
    it changes nothing in the run; the compiled trainer is cached and reused by the search.
    Returns compile_s, chunk_s and pop_steps_per_s (population env steps per second).
    """
    cfg = exp.cfg
    n = cfg.n_whales
    trainer = exp.engine.trainer(n, exp._search_max_batch())
    dim = exp.space.dims["batch_size"]
    hp = _hparams({**{k: np.full(n, v) for k, v in REFERENCE_HP.items()},
                   "batch_size": np.linspace(dim.lo, dim.hi, n).round().astype(np.int32)})
    t0 = time.monotonic()
    state = trainer.init(jax.random.fold_in(exp.root_key, 99), hp)
    state = trainer.run_chunk(state)
    jax.block_until_ready(state)
    compile_s = time.monotonic() - t0
    while (not trainer.is_done(state)
           and int(np.min(trainer.progress(state)["steps"])) < cfg.warmup_steps):
        state = trainer.run_chunk(state)
    steps0 = trainer.progress(state)["steps"].max()
    t1 = time.monotonic()
    state = trainer.run_chunk(state)
    jax.block_until_ready(state)
    chunk_s = time.monotonic() - t1
    steps = max(int(trainer.progress(state)["steps"].max() - steps0), 1)
    return {"compile_s": compile_s, "chunk_s": chunk_s, "pop_steps_per_s": steps / chunk_s}


def estimate(cfg: ExperimentConfig, cal: dict[str, float]) -> dict[str, float]:
    """Upper-bound wall time (s) of each stage from a calibration (episodes at max length)."""
    per = cfgmod.training_steps_max(cfg)
    rate = cal["pop_steps_per_s"]
    search = cfg.n_iterations * per / rate
    lanes = 2 * cfg.n_seeds
    final = per / rate * max(lanes / cfg.n_whales, 1.0)
    # greedy steps need no update: count them at a tenth of a training step (rough)
    val = 0.1 * cfg.val_episodes * cfg.val_max_steps / rate * max(lanes / cfg.n_whales, 1.0)
    compile_s = 3 * cal["compile_s"]
    return {"search_s": search, "final_s": final, "validation_s": val, "compile_s": compile_s,
            "total_s": search + final + val + compile_s}


def final_keys(seed: int, n_seeds: int) -> jax.Array:
    """The keys of the final stage's n_seeds trainings of a run with this master seed."""
    return jax.random.split(jax.random.fold_in(jax.random.key(seed), 1), n_seeds)


def write_artefacts(run_dir: Path, result: dict[str, Any]) -> None:
    """result.json, tables, records, figures and report.md into run_dir."""
    atomic_write_json(run_dir / RESULT_FILE, result)
    report.write_report(run_dir, result)
    plots.write_figures(run_dir, result)


def _space(cfg: ExperimentConfig):
    from woa_jax import space

    return space.preset(cfg.space)


def default_run_dir(cfg: ExperimentConfig) -> Path:
    """runs/<preset>-<YYYYmmdd-HHMMSS>."""
    return Path("runs") / f"{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}"


def prepare_run_dir(run_dir: Path, cfg: ExperimentConfig, resume: bool) -> None:
    """See Experiment.prepare."""
    stored = run_dir / CONFIG_FILE
    if resume:
        if not stored.exists():
            raise cfgmod.ConfigError(f"option 'resume': {str(run_dir)!r} holds no "
                                     f"{CONFIG_FILE}; allowed: a run directory of this tool")
        old = cfgmod.load_toml(stored)
        d = cfgmod.diff(old, cfg.to_dict())
        if d:
            detail = "; ".join(f"{k}: stored {old.get(k)!r}, now {cfg.to_dict().get(k)!r}"
                               for k in d)
            raise cfgmod.ConfigError(f"option 'resume': the config differs from the stored "
                                     f"run's in {', '.join(d)} ({detail}); refusing to resume")
        return
    if run_dir.exists() and any(run_dir.iterdir()):
        raise cfgmod.ConfigError(
            f"option 'run_dir': {str(run_dir)!r} exists and is not empty; allowed: a new or "
            f"empty directory, or resume it with --resume {run_dir}")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        raise cfgmod.ConfigError(f"option 'run_dir': cannot write to {str(run_dir)!r} "
                                 f"({err.strerror}); allowed: a writable directory") from err
    atomic_write_bytes(stored, cfgmod.toml_text(cfg).encode())


def records_from_results(iteration: int, eid: str, values: dict[str, Any],
                         res: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """One JSON-ready record per whale: hyperparameters, fitness, status, learning curves."""
    recs = []
    n = len(res["fitness"])
    for i in range(n):
        m = np.asarray(res["episode_mask"][i], bool)
        curve = lambda k: np.asarray(res[k][i])[m].tolist()  # noqa: E731, B023
        hp = {k: (int(values[k][i]) if k == "batch_size" else float(values[k][i]))
              for k in HP_NAMES}
        recs.append({
            "iteration": iteration, "whale": i, "eval_id": eid, "hparams": hp,
            "fitness": float(res["fitness"][i]), "status": str(res["status"][i]),
            "episodes": int(res["episodes"][i]), "env_steps": int(res["steps"][i]),
            "updates": int(res["updates"][i]),
            "episode_reward": curve("episode_reward"), "episode_steps": curve("episode_steps"),
            "episode_distance": curve("episode_distance"),
            "episode_critic_loss": curve("episode_critic_loss"),
            "episode_actor_loss": curve("episode_actor_loss"),
        })
        if "retries" in res:  # the Ray executor: reruns of the whale's task
            recs[-1]["retries"] = int(res["retries"][i])
    return recs


def _best_record(records: list[dict[str, Any]], best: dict[str, Any] | None) -> dict[str, Any]:
    """The record of the optimiser's leader (matching values), else the highest fitness."""
    def fit(r: dict) -> float:
        return r["fitness"] if np.isfinite(r["fitness"]) else -np.inf

    if best is not None:
        same = [r for r in records if all(
            np.isclose(r["hparams"][n], best[n], rtol=1e-5, atol=0) for n in HP_NAMES)]
        if same:
            return max(same, key=fit)
    return max(records, key=fit)


def search_summary(result: Any, records: list[dict[str, Any]], space: Any) -> dict[str, Any]:
    """Best point, at-bound flags, bounds and per-iteration positions/fitness for the report."""
    its: dict[int, list[dict]] = {}
    for r in records:
        its.setdefault(r["iteration"], []).append(r)
    iterations, best_so_far = [], -np.inf
    for t in sorted(its):
        rs = sorted(its[t], key=lambda r: r["whale"])
        fit = [r["fitness"] for r in rs]
        fin = [f for f in fit if np.isfinite(f)]
        best_so_far = max([best_so_far, *fin])
        iterations.append({"iteration": t, "fitness": fit, "best_so_far": best_so_far,
                           "values": {n: [r["hparams"][n] for r in rs] for n in HP_NAMES}})
    best_values = _result_best_values(result)
    rb = _best_record(records, best_values)
    best_values = best_values or rb["hparams"]
    at_bound = _result_at_bound(result, space, best_values)
    points = getattr(getattr(result, "history", None), "positions", None)  # unit box [T, N, D]
    if points is None:
        points = space.encode({n: np.asarray([r["hparams"][n] for r in records], float)
                               for n in HP_NAMES})
    return {
        "best_values": best_values,
        "best_fitness": float(getattr(result, "best_fitness", rb["fitness"])),
        "best_iteration": rb["iteration"], "best_whale": rb["whale"],
        "n_evaluations": int(getattr(result, "n_evaluations", len(records))),
        "warning": getattr(result, "warning", None),
        "at_bound": at_bound,
        "bound_share": space.bound_share(points),  # of all evaluated points (1 % of the box)
        "bounds": {d["name"]: [d["lo"], d["hi"]] for d in space.describe()},
        "space": space.describe(),
        "iterations": iterations,
    }


def _result_best_values(result: Any) -> dict[str, Any] | None:
    for attr in ("best_values", "best", "best_params"):
        v = getattr(result, attr, None)
        if isinstance(v, dict):
            return {n: (int(np.asarray(v[n])) if n == "batch_size" else float(np.asarray(v[n])))
                    for n in HP_NAMES}
    return None


def _result_at_bound(result: Any, space: Any, best_values: dict[str, Any]) -> dict[str, bool]:
    v = getattr(result, "at_bound", None)
    if isinstance(v, dict):
        return {n: bool(v[n]) for n in HP_NAMES}
    if v is not None:
        return {n: bool(x) for n, x in zip(HP_NAMES, np.asarray(v).tolist(), strict=True)}
    unit = space.encode({n: np.asarray(best_values[n], float) for n in HP_NAMES})
    return space.at_bound(unit)


EPISODE_KEYS = ("episode_reward", "episode_steps", "episode_distance", "mean_reward_per_step")


def final_summary(values: dict[str, np.ndarray], res: dict[str, np.ndarray],
                  val: dict[str, np.ndarray], s: int,
                  drive: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """Per set (optimised, reference): hyperparameters and, per seed, training, validation
    and (``drive``) the greedy episode on the training track."""
    recs = records_from_results(-1, "final", values, res)
    out: dict[str, Any] = {}
    for j, which in enumerate(("optimised", "reference")):
        runs = []
        for seed in range(s):
            lane = j * s + seed
            run = {"seed": seed, "lane": lane, "train": recs[lane],
                   "validation": {k: np.asarray(val[k][lane]).tolist() for k in EPISODE_KEYS}}
            if drive is not None:
                run["train_track_drive"] = {k: np.asarray(drive[k][lane]).tolist()
                                            for k in EPISODE_KEYS}
            runs.append(run)
        out[which] = {"hparams": recs[j * s]["hparams"], "runs": runs}
    return out


def seeds_info(cfg: ExperimentConfig) -> dict[str, str]:
    """How every random stream derives from the master seed (for the report)."""
    return {
        "master seed": str(cfg.seed),
        "WOA": f"optimize(seed={cfg.seed}); each iteration's training key comes from the "
        "optimiser's key stream (fitness_with_key=True), split per whale by the trainer",
        "final trainings": f"jax.random.split(fold_in(key({cfg.seed}), 1), n_seeds); seed s of "
        "the optimised and of the reference set share key s",
        "validation": f"fold_in(key({cfg.seed}), 2)",
    }


def enable_compile_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache (later runs skip most compile time).

    Args:
      path: cache dir; None: $WOA_JAX_COMPILE_CACHE or ~/.cache/woa_jax/xla; "off": disabled.
    Returns:
      The dir used, or None when disabled. Results do not depend on it.
    """
    path = path or os.environ.get("WOA_JAX_COMPILE_CACHE") or str(
        Path.home() / ".cache" / "woa_jax" / "xla")
    if path.lower() in ("off", "none", "0", ""):
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def run_experiment(cfg: ExperimentConfig, run_dir: str | os.PathLike | None = None,
                   resume: bool = False, engine: Engine | None = None,
                   command: str = "") -> dict[str, Any]:
    """Run (or resume) the whole protocol; returns the result dict (also in result.json)."""
    exp = Experiment(cfg, run_dir=run_dir, engine=engine, command=command)
    exp.prepare(resume=resume)
    return exp.run()


def make_ddpg_fitness(cfg: ExperimentConfig, run_dir: str | os.PathLike,
                      engine: Engine | None = None) -> Callable[[Any, dict], np.ndarray]:
    """A ready-made host fitness for `optimize(..., fitness_with_key=True)`.

    Each call trains the given whales with DDPG on cfg.train_track for cfg's budget and
    returns their accumulated training reward (the paper's fitness); trainings are
    checkpointed under run_dir/evals.
    """
    exp = Experiment(cfg, run_dir=run_dir, engine=engine,
                     progress=RunProgress(1, quiet=True))
    Path(run_dir).mkdir(parents=True, exist_ok=True)
    return exp.fitness


def install_sigint(exp: Experiment) -> None:
    """SIGINT sets exp.stop_requested (checkpoint after the chunk); a second one aborts."""

    def handler(signum: int, frame: Any) -> None:
        if exp.stop_requested:
            raise KeyboardInterrupt
        exp.stop_requested = True
        print("\nSIGINT: stopping after the current chunk with a checkpoint "
              "(press Ctrl-C again to abort)", file=sys.stderr, flush=True)

    signal.signal(signal.SIGINT, handler)


__all__ = ["Engine", "Experiment", "Interrupted", "run_experiment", "make_ddpg_fitness",
           "write_artefacts"]
