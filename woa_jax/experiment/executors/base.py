"""What an executor is given (a `Job`) and what it is: `Executor`, and its error."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from woa_jax.experiment.config import ConfigError, ExperimentConfig
from woa_jax.experiment.training import Hooks

EXECUTORS = ("local", "ray")


class ExecutorError(ConfigError):
    """The executor cannot run here (Ray missing, bad option); the message names the fix."""


@dataclass(frozen=True)
class Job:
    """One population training of the search, as plain data.

    cfg: the run's config; key: the population's key (split into one key per whale as
    `ddpg_jax`'s trainer splits it); values: the whales' hyperparameters, arrays [N] by
    name; max_batch: the search's padded minibatch (it fixes the compiled program);
    work_dir: where the executor may keep what lets a killed training resume.
    """

    cfg: ExperimentConfig
    key: Any
    values: dict[str, np.ndarray]
    max_batch: int
    work_dir: Path

    @property
    def n(self) -> int:
        """Number of whales."""
        return int(np.asarray(next(iter(self.values.values()))).shape[0])


class Executor(Protocol):
    """Trains the whales of a `Job` to the end and returns their results."""

    name: str

    def run(self, job: Job, hooks: Hooks) -> dict[str, np.ndarray]:
        """The trainer's per-whale results (``fitness`` f64-able [N], curves, status ...);
        progress, messages and time spent go to `hooks`."""
        ...

    def close(self) -> None:
        """Release what the executor holds."""
        ...
