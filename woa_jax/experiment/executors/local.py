"""The ``local`` executor: a WOA iteration's whales as one vmapped program in this process."""

from __future__ import annotations

import numpy as np

from woa_jax.experiment.executors.base import Job
from woa_jax.experiment.training import Engine, Hooks, hparams, train_to_end


class LocalExecutor:
    """The whales of a job as one population program here (chunked, checkpointed, resumable
    mid-training), the default.

    Args:
      engine: the trainers' builder (default: one for the first job's config).
    """

    name = "local"

    def __init__(self, engine: Engine | None = None):
        self.engine = engine

    def run(self, job: Job, hooks: Hooks) -> dict[str, np.ndarray]:
        """See `Executor.run`."""
        if self.engine is None:
            self.engine = Engine(job.cfg)
        trainer = self.engine.trainer(job.n, job.max_batch)
        res, _ = train_to_end(trainer, job.key, hparams(job.values), job.work_dir, job.cfg,
                              keep_state=False, hooks=hooks, what="search_s")
        return res

    def close(self) -> None:
        """Nothing to release (the engine's envs are its owner's)."""
