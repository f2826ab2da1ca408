"""A short timing calibration before a run, and the run's time estimate from it."""

from __future__ import annotations

import time
from typing import Any

import jax
import numpy as np

from ddpg_jax.config import REFERENCE_HP
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment.config import ExperimentConfig
from woa_jax.experiment.stages import Experiment
from woa_jax.experiment.training import Interrupted, hparams


def calibrate(exp: Experiment) -> dict[str, float]:
    """Time the search's trainer: compile, then one chunk past the warm-up.

    Uses the reference hyperparameters for every whale, with batch sizes spread evenly over
    the search space's range (a whale costs what its own batch costs, see
    ``batch_bucket_step``: this is a drawn population's expected cost), and its own key, so
    it changes nothing in the run; the compiled trainer is cached and reused by the search.
    Returns compile_s, chunk_s and pop_steps_per_s (population env steps per second).
    Raises Interrupted after a chunk when ``exp.stop_requested`` (Ctrl-C).
    """
    cfg = exp.cfg
    n = cfg.n_whales
    trainer = exp.engine.trainer(n, exp.max_batch)
    dim = exp.space.dims["batch_size"]
    hp = hparams({**{k: np.full(n, v) for k, v in REFERENCE_HP.items()},
                  "batch_size": np.linspace(dim.lo, dim.hi, n).round().astype(np.int32)})
    def chunk(state: Any) -> Any:
        state = jax.block_until_ready(trainer.run_chunk(state))
        if exp.stop_requested:
            raise Interrupted("stopped during the calibration, before the run's first training")
        return state

    t0 = time.monotonic()
    state = chunk(trainer.init(jax.random.fold_in(exp.root_key, 99), hp))
    compile_s = time.monotonic() - t0
    while (not trainer.is_done(state)
           and int(np.min(trainer.progress(state)["steps"])) < cfg.warmup_steps):
        state = chunk(state)
    steps0 = trainer.progress(state)["steps"].max()
    t1 = time.monotonic()
    state = chunk(state)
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
