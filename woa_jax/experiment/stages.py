"""The paper's protocol (Sections 4.3 and 5) over one run directory: `Experiment`.

Stages, each resumable from the run directory:

1. search: WOA over the five hyperparameters; a whale's fitness is its accumulated training
   reward on the training track (Algorithm 3); each iteration's whales train as one jitted
   program (`ddpg_jax.make_train`) through an executor, in chunks checkpointed atomically;
2. final: the best whale's and the reference (Lillicrap) hyperparameters each train fresh
   agents over `n_seeds` seeds, as one population of 2 x n_seeds lanes; seed s of both sets
   uses the same key (common random numbers);
3. validation: every final agent is evaluated greedily on the validation track for
   `val_episodes` episodes of at most `val_max_steps` steps;
4. report: tables, figures, records and report.md (`woa_jax.experiment.reporting`).

Resume: every finished training's results are kept under ``evals/<id>`` (the id hashes the
training's key and hyperparameters), and unfinished ones keep their last chunk's state, so a
killed run redoes at most one checkpoint interval of work and ends bitwise equal (CPU) to an
uninterrupted one.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization

import torcs_bridge
from ddpg_jax.checkpoint import agent_from_state, agent_to_bytes
from ddpg_jax.config import HP_NAMES, REFERENCE_HP
from ddpg_jax.train import key_data
from woa_jax import checkpoint as woa_checkpoint
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment import runtime
from woa_jax.experiment.backends import car_options, track_lengths
from woa_jax.experiment.config import ExperimentConfig
from woa_jax.experiment.executors import Executor, Job, LocalExecutor
from woa_jax.experiment.hparams import search_max_batch, search_space
from woa_jax.experiment.progress import RunProgress
from woa_jax.experiment.records import (
    final_from_json,
    final_summary,
    record_from_json,
    records_from_results,
    search_from_json,
    search_summary,
    seeds_info,
)
from woa_jax.experiment.reporting import plots, report
from woa_jax.experiment.runstore import (
    AGENTS_FILE,
    FINAL_FILE,
    RESULT_FILE,
    RESULTS_FILE,
    SEARCH_FILE,
    STATE_FILE,
    TIMING_FILE,
    atomic_write_bytes,
    atomic_write_json,
    default_run_dir,
    eval_id,
    load_npz,
    prepare_run_dir,
    read_json,
)
from woa_jax.experiment.runtime import loadavg, machine_info
from woa_jax.experiment.training import Engine, Hooks, hparams, train_to_end
from woa_jax.search import optimize

log = logging.getLogger(__name__)


class Experiment:
    """The protocol over one run directory; every stage resumes from what is on disk.

    Args:
      cfg: the validated experiment config; its runtime choices are resolved here
        (`runtime.resolve`: the deterministic CPU flag applied, or a warning where JAX
        already runs without it, the platform and lane group filled in), so a notebook
        computes as `python -m woa_jax.run` does; ``self.cfg`` is the resolved config.
      run_dir: where checkpoints and artefacts go (default cfg.run_dir).
      engine: trainers/evaluators (default: ddpg_jax on cfg's backends).
      progress: a RunProgress (default: built from cfg.progress).
      command: the command line, for the report.
      executor: where the search's trainings run (`woa_jax.experiment.executors`; default
        local, on this experiment's engine: one population program per iteration here).
    """

    def __init__(self, cfg: ExperimentConfig, run_dir: str | os.PathLike | None = None,
                 engine: Engine | None = None, progress: RunProgress | None = None,
                 command: str = "", executor: Executor | None = None):
        self.cfg = cfg = runtime.resolve(cfg)  # before any JAX computation
        self.run_dir = Path(run_dir or cfg.run_dir or default_run_dir(cfg))
        self.engine = engine or Engine(cfg)
        self.executor = executor or LocalExecutor(self.engine)
        self.space = search_space(cfg.space)
        self.max_batch = search_max_batch(self.space)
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

    def add_time(self, phase: str, seconds: float) -> None:
        """Add `seconds` to the run's time in `phase` (timing.json)."""
        self._timing[phase] = self._timing.get(phase, 0.0) + seconds
        atomic_write_json(self.run_dir / TIMING_FILE, self._timing)

    def hooks(self, phase: str) -> Hooks:
        """The progress, messages, timing and stop request a training reports to."""
        return Hooks(progress=self.progress.update, message=self.progress.message,
                     spent=lambda s: self.add_time(phase, s),
                     stop=lambda: self.stop_requested)

    # ---- one population training, chunked and checkpointed ------------------------------
    def train(self, trainer: Any, key: Any, hp: Any, work_dir: Path, keep_state: bool,
              phase: str) -> tuple[dict[str, np.ndarray], Any]:
        """Train a population to the end here, resuming from work_dir; (results, state).

        See `training.train_to_end`; the time goes to `phase` in timing.json.
        """
        out = train_to_end(trainer, key, hp, work_dir, self.cfg, keep_state,
                           self.hooks(phase), what=phase)
        self.progress.add_done(hp.n)
        return out

    # ---- stage 1: the search ------------------------------------------------------------
    def fitness(self, key: Any, values: dict[str, np.ndarray]) -> np.ndarray:
        """Host fitness for `optimize`: train the whales, return accumulated rewards [N]."""
        eid = eval_id(key, values)
        job = Job(cfg=self.cfg, key=key, values=values, max_batch=self.max_batch,
                  work_dir=self.run_dir / "evals" / eid)
        done = job.work_dir / RESULTS_FILE
        if done.exists():
            log.debug("training %s done before, its results reused", eid)
        res = load_npz(done) if done.exists() else self.executor.run(job, self.hooks("search_s"))
        self.progress.add_done(job.n)
        self._last_eval = (eid, values, res)
        return np.asarray(res["fitness"], np.float64)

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
            recs += [record_from_json(r) for r in read_json(p)]
        return recs

    def search_iterations_done(self) -> int:
        """Search iterations the optimiser's checkpoint holds (0 for a fresh run)."""
        saved = woa_checkpoint.load(self.run_dir / "woa")
        return 0 if saved is None else int(np.asarray(saved["state"]["iteration"]))

    def search(self) -> dict[str, Any]:
        """Stage 1: the WOA search (resumed from its checkpoints); the search summary."""
        path = self.run_dir / SEARCH_FILE
        if path.exists():
            return search_from_json(read_json(path))
        self.progress.phase(f"search ({self.cfg.optimizer}: {self.cfg.n_whales} trainings x "
                            f"{self.cfg.n_iterations} iterations)")
        done = self.search_iterations_done()
        if done:  # the optimiser resumes after them without training their whales again
            n, t = self.cfg.n_whales, self.cfg.n_iterations
            self.progress.message(f"resuming the search at iteration {done + 1} of {t}: "
                                  f"{done * n} of its {t * n} trainings are done")
            self.progress.add_done(done * n)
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
            return final_from_json(read_json(path))
        s = self.cfg.n_seeds
        best = {n: search["best_values"][n] for n in HP_NAMES}
        values = {n: np.asarray([best[n]] * s + [REFERENCE_HP[n]] * s,
                                np.int32 if n == "batch_size" else np.float32)
                  for n in HP_NAMES}
        seed_keys = final_keys(self.cfg.seed, s)
        keys = key_data(jax.numpy.concatenate([seed_keys, seed_keys]))
        # a population of the search's size reuses its compiled trainer (same padded batch)
        max_batch = (self.max_batch if 2 * s == self.cfg.n_whales
                     else int(max(values["batch_size"])))
        trainer = self.engine.trainer(2 * s, max_batch)
        self.progress.phase(f"final trainings (optimised and reference x {s} seeds)")
        res, state = self.train(trainer, keys, hparams(values), self.run_dir / "final",
                                keep_state=True, phase="final_s")
        self.progress.phase("validation")
        t0 = time.monotonic()
        val = self.engine.evaluate(jax.random.fold_in(self.root_key, 2), trainer, state)
        drive = self.engine.evaluate(jax.random.fold_in(self.root_key, 3), trainer, state,
                                     purpose="drive")
        self.add_time("validation_s", time.monotonic() - t0)
        out = final_summary(values, res, val, s, drive)
        atomic_write_json(path, out)
        if (self.run_dir / "final" / STATE_FILE).exists():
            self._save_agents(state, trainer.config)
        return out

    def _save_agents(self, state: Any, config: Any) -> None:
        """Keep the trained final agents for later use: the actors' parameters, and the
        agents with their config (``final/agents.agent.msgpack``, lanes: optimised seeds,
        then reference seeds), which ``python -m benchmarks.agent_transfer`` drives."""
        final = self.run_dir / "final"
        atomic_write_bytes(final / "actors.msgpack", serialization.to_bytes(state.learner.actor))
        atomic_write_bytes(final / AGENTS_FILE, agent_to_bytes(
            agent_from_state(state, config, car_options(self.cfg))))
        (final / STATE_FILE).unlink()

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
                        "load average at report (1/5/15 min)": loadavg()},
        }
        if "torcs" in (self.cfg.backend, self.cfg.resolved_validate_backend):
            # this process only: with the Ray executor the training pools live on the workers
            result["torcs_pools"] = torcs_bridge.pool_stats()
        write_artefacts(self.run_dir, result)
        return result

    def _timing_summary(self, session_s: float) -> dict[str, float]:
        t = dict(self._timing)
        t["total_s"] = sum(t.get(k, 0.0) for k in ("search_s", "final_s", "validation_s"))
        t["last_session_s"] = session_s
        return t


def final_keys(seed: int, n_seeds: int) -> jax.Array:
    """The keys of the final stage's n_seeds trainings of a run with this master seed."""
    return jax.random.split(jax.random.fold_in(jax.random.key(seed), 1), n_seeds)


def write_artefacts(run_dir: Path, result: dict[str, Any]) -> None:
    """result.json, tables, records, figures and report.md into run_dir."""
    atomic_write_json(run_dir / RESULT_FILE, result)
    report.write_report(run_dir, result)
    plots.write_figures(run_dir, result)


def run_experiment(cfg: ExperimentConfig, run_dir: str | os.PathLike | None = None,
                   resume: bool = False, engine: Engine | None = None,
                   command: str = "") -> dict[str, Any]:
    """Run (or resume) the whole protocol; returns the result dict (also in result.json).

    The notebook's entry point: it resolves cfg's runtime as the command line does
    (`Experiment`), so both compute the same.
    """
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
