"""Where a WOA iteration's whale trainings run: here (``local``) or as Ray tasks (``ray``).

An executor is given a `Job` (config, key, hyperparameters, work dir) and returns the
trainings' results; the experiment keeps the records, the timing and the progress.
"""

from __future__ import annotations

from woa_jax.experiment.executors.base import EXECUTORS, Executor, ExecutorError, Job
from woa_jax.experiment.executors.local import LocalExecutor
from woa_jax.experiment.executors.ray_executor import RayExecutor
from woa_jax.experiment.training import Engine


def make_executor(name: str = "local", address: str | None = None, chunk_size: int = 0,
                  max_retries: int = 3, cpus_per_task: float = 1.0,
                  engine: Engine | None = None,
                  worker_env: dict[str, str] | None = None) -> Executor:
    """The executor called `name` (local | ray), with its options; clear errors otherwise.

    engine: the local executor's trainers (pass the experiment's, to share its compiles).
    worker_env: the Ray workers' environment variables (`runtime.worker_env(cfg)`).
    """
    if name == "local":
        return LocalExecutor(engine)
    if name == "ray":
        return RayExecutor(address=address, chunk_size=chunk_size, max_retries=max_retries,
                           cpus_per_task=cpus_per_task, worker_env=worker_env)
    raise ExecutorError(f"option 'executor': {name!r} is not allowed; allowed: "
                        f"{', '.join(EXECUTORS)}")


__all__ = ["EXECUTORS", "Executor", "ExecutorError", "Job", "LocalExecutor", "RayExecutor",
           "make_executor"]
