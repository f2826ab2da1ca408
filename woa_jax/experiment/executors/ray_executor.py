"""The ``ray`` executor: a WOA iteration's whales as Ray tasks.

The iteration's whales are split into contiguous chunks; each chunk is one Ray task that
trains its whales as one jitted program on a worker. A whale gets the same key as under
``local`` (the population key split into one key per whale, exactly as `ddpg_jax`'s trainer
splits it) and the whales of a population never interact. On the JAX backend the training
program computes the whales in lane groups (``lane_group``, by default 1 on a CPU): a
whale's numerics depend only on its group, so chunks that start at multiples of the group
size (the default chunking rounds to them) give results bitwise equal to ``local`` on the
CPU (tested). Other chunks are other programs (XLA's CPU code depends on the vmapped batch
width: vectorised sums, FMA contraction): they start equal up to float rounding, but
training amplifies it into a different, equally valid training (docs/notes/issue-7.md); a
given chunk size is itself reproducible (bitwise from run to run, and after retries and
resumes). On the TORCS backend a task builds its own batched env on the worker, so its
whales drive TORCS instances on the worker's node. The WOA state stays on the driver.

Faults: a worker that dies mid-task has its task rerun by Ray (``max_retries``, bounded)
with the same arguments (hyperparameters and keys); each whale's record carries the number
of retries of its task. Every finished chunk is written to ``evals/<id>/chunk_*.npz`` on the
driver as it arrives, so a driver killed mid-iteration resumes (``--resume``) without
redoing the chunks that had finished.

Ray is optional (``pip install ".[ray]"``); it is imported only by `RayExecutor`.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.train import whale_keys
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment.backends import check_backend
from woa_jax.experiment.executors.base import ExecutorError, Job
from woa_jax.experiment.executors.chunks import (
    balanced_chunk_size,
    bitwise_chunking,
    chunk_file,
    chunk_slices,
    merge_results,
    take,
)
from woa_jax.experiment.runstore import RESULTS_FILE, load_npz, save_npz
from woa_jax.experiment.training import (
    Engine,
    Hooks,
    Interrupted,
    budget_fractions,
    hparams,
    lane_group,
)

RAY_INSTALL = 'pip install ".[ray]"'

# ------------------------------------------------------------------------------------------
# the worker side
# ------------------------------------------------------------------------------------------

# per worker process: the resolved config (runtime choices included) as JSON -> Engine
_WORKER_ENGINES: dict[str, Any] = {}


def _worker_trainer(cfg_dict: dict[str, Any], n: int, max_batch: int) -> Any:
    """The (cached) population trainer of n whales for this config, on this worker; the
    Engine resolves the driver's resolved config here, so a worker that cannot compute as
    it says (another platform, no deterministic flag) refuses instead of differing."""
    tag = json.dumps(cfg_dict, sort_keys=True)
    if tag not in _WORKER_ENGINES:
        cfg = cfgmod.from_dict(cfg_dict)
        check_backend(cfg.backend)  # TORCS and the robot on this node
        _WORKER_ENGINES[tag] = Engine(cfg)
    return _WORKER_ENGINES[tag].trainer(n, max_batch)


def train_chunk(cfg_dict: dict[str, Any], keys: np.ndarray, values: dict[str, np.ndarray],
                max_batch: int, name: str, tracker: Any = None,
                pid_dir: str | None = None, hold_s: float = 0.0) -> dict[str, np.ndarray]:
    """One Ray task: train a chunk of whales (one vmapped program) to the end.

    Args:
      cfg_dict: the experiment config (`ExperimentConfig.to_dict()`).
      keys: the chunk's per-whale raw keys, uint32 [n, 2] (`ddpg_jax.train.whale_keys`).
      values: the chunk's hyperparameters, arrays [n] by search-space name.
      max_batch: the padded minibatch of the search (fixes the compiled program).
      name: the task's name (its whales), for the tracker and the pid file.
      tracker: a `Tracker` actor handle (attempt count and progress), or None.
      pid_dir: if set, write ``<name>.<attempt>.pid`` there (tests kill that worker).
      hold_s: tests only: sleep this long after writing the pid (a window to kill it in).
    Returns:
      The trainer's per-whale results plus ``retries`` (int32 [n]: reruns of this task)
      and ``task_s`` (f64 [n]: the task's wall time on the worker, trainer build included).
    """
    attempt = 0
    if tracker is not None:
        import ray

        attempt = int(ray.get(tracker.start.remote(name)))
    if pid_dir:
        Path(pid_dir, f"{name}.{attempt}.pid").write_text(str(os.getpid()))
    time.sleep(hold_s)
    t0 = time.monotonic()
    n = int(np.asarray(keys).shape[0])
    trainer = _worker_trainer(cfg_dict, n, max_batch)
    state = trainer.init(np.asarray(keys), hparams(values))
    cfg = cfgmod.from_dict(cfg_dict)
    while not trainer.is_done(state):
        state = trainer.run_chunk(state)
        if tracker is not None:
            tracker.report.remote(name, budget_fractions(cfg, trainer.progress(state)).tolist())
    res = trainer.results(state)
    res["retries"] = np.full(n, attempt, np.int32)
    res["task_s"] = np.full(n, time.monotonic() - t0, np.float64)
    return res


class Tracker:
    """A small Ray actor: counts each task's attempts and holds its whales' progress."""

    def __init__(self) -> None:
        self.attempts: dict[str, int] = {}
        self.fracs: dict[str, list[float]] = {}

    def start(self, name: str) -> int:
        """Register an attempt of task `name`; returns its index (0 = first run)."""
        a = self.attempts.get(name, -1) + 1
        self.attempts[name] = a
        self.fracs[name] = []
        return a

    def report(self, name: str, fracs: list[float]) -> None:
        """The task's whales' fractions of their training budget."""
        self.fracs[name] = list(fracs)

    def snapshot(self) -> dict[str, list[float]]:
        """Every task's last reported fractions."""
        return dict(self.fracs)


# ------------------------------------------------------------------------------------------
# the driver side
# ------------------------------------------------------------------------------------------


def import_ray() -> Any:
    """Import ray, or fail with a message that says how to install it."""
    try:
        import ray
    except ImportError as err:
        raise ExecutorError(
            f"option 'executor': ray is not installed ({err}); install the extra with "
            f'{RAY_INSTALL} (in the project checkout; or pip install "woa-jax[ray]"), '
            "or use --executor local") from err
    return ray


class RayExecutor:
    """Each iteration's whales as Ray tasks, one vmapped program per chunk of whales.

    Args:
      address: None (use the running Ray of this process, else start a local one), "auto"
        (the cluster this machine belongs to: `ray start`) or "HOST:PORT".
      chunk_size: whales per task; 0 = one chunk per worker (ceil(N / workers), workers =
        the cluster's CPUs / cpus_per_task).
      max_retries: reruns of a task whose worker died (Ray's max_retries), >= 0.
      cpus_per_task: CPUs each task reserves (TORCS: about one per whale of the chunk).
      pid_dir: tests only: tasks write their worker's pid there.
      hold_s: tests only: tasks wait this long after writing their pid.
      poll_s: seconds between progress polls.
      worker_env: environment variables of the workers when this executor starts Ray
        (`runtime.worker_env(cfg)`: XLA_FLAGS as the config asks); the runtime choices
        themselves travel in each task's config.
    """

    name = "ray"

    def __init__(self, address: str | None = None, chunk_size: int = 0, max_retries: int = 3,
                 cpus_per_task: float = 1.0, pid_dir: str | None = None, hold_s: float = 0.0,
                 poll_s: float = 0.5, worker_env: dict[str, str] | None = None):
        if chunk_size < 0:
            raise ExecutorError(f"option 'chunk_size': must be >= 0 (0 = one chunk per "
                                f"worker), got {chunk_size}")
        if max_retries < 0:
            raise ExecutorError(f"option 'max_retries': must be >= 0, got {max_retries}")
        if cpus_per_task <= 0:
            raise ExecutorError(f"option 'cpus_per_task': must be > 0, got {cpus_per_task}")
        self.ray = import_ray()
        self.address = address
        self.chunk_size = int(chunk_size)
        self.max_retries = int(max_retries)
        self.cpus_per_task = float(cpus_per_task)
        self.pid_dir = pid_dir
        self.hold_s = float(hold_s)
        self.poll_s = poll_s
        self.worker_env = dict(worker_env or {})
        self._started = False
        self._warned = False
        self._task = None
        self._tracker = None

    # ---- connection ------------------------------------------------------------------------
    def connect(self) -> None:
        """Join (or start) Ray and create the tracker actor; idempotent."""
        ray = self.ray
        if not ray.is_initialized():
            ray.init(address=self.address, include_dashboard=False, log_to_driver=True,
                     runtime_env={"env_vars": self.worker_env})
            self._started = True
        if self._task is None:
            self._task = ray.remote(train_chunk)
            self._tracker = ray.remote(num_cpus=0)(Tracker).remote()

    def workers(self) -> int:
        """How many tasks the cluster runs at once (its CPUs / cpus_per_task)."""
        self.connect()
        cpus = float(self.ray.cluster_resources().get("CPU", 1.0))
        return max(1, int(cpus // self.cpus_per_task))

    def close(self) -> None:
        """Shut Ray down if this executor started it."""
        if self._started and self.ray.is_initialized():
            self.ray.shutdown()
        self._started, self._task, self._tracker = False, None, None

    # ---- one iteration ---------------------------------------------------------------------
    def run(self, job: Job, hooks: Hooks) -> dict[str, np.ndarray]:
        """See `Executor.run`: chunks as Ray tasks, results streamed back in order.

        Writes ``results.npz`` into the job's work dir, then drops the chunks' files.
        """
        t0 = time.monotonic()
        res = self._train(job, hooks)
        save_npz(job.work_dir / RESULTS_FILE, res)
        for p in job.work_dir.glob("chunk_*.npz"):
            p.unlink()
        hooks.spent(time.monotonic() - t0)
        return res

    def _train(self, job: Job, hooks: Hooks) -> dict[str, np.ndarray]:
        ray = self.ray
        self.connect()
        n, work = job.n, job.work_dir
        group = lane_group(job.cfg)
        size = self.chunk_size or balanced_chunk_size(n, self.workers(), group)
        slices = chunk_slices(n, size)
        if not bitwise_chunking(n, slices, group) and not self._warned:
            self._warned = True
            fix = (f"a multiple of lane_group={group}" if group is not None
                   else f"{n} (one task per iteration)")
            hooks.message(
                f"ray executor: {len(slices)} chunks of <= {size} of {n} whales: reproducible "
                "for this chunk size, but not bitwise the local executor (XLA's CPU code "
                "depends on how many whales share a vmapped batch; training amplifies the "
                f"rounding); --ray-chunk-size {fix} is bitwise local; keep the chunk size on "
                "--resume")
        keys = np.asarray(whale_keys(job.key, n))
        cfg_dict = job.cfg.to_dict()
        parts: dict[int, dict[str, np.ndarray]] = {}
        pending: dict[Any, int] = {}
        task = self._task.options(max_retries=self.max_retries, retry_exceptions=False,
                                  num_cpus=self.cpus_per_task)
        names = {i: f"{eid_short(work)}-w{sl.start}-{sl.stop - 1}" for i, sl in
                 enumerate(slices)}
        for i, sl in enumerate(slices):
            f = chunk_file(work, sl)
            if f.exists():
                parts[i] = load_npz(f)  # finished before a driver restart
                continue
            ref = task.remote(cfg_dict, keys[sl], take(job.values, sl), job.max_batch,
                              names[i], self._tracker, self.pid_dir, self.hold_s)
            pending[ref] = i
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1, timeout=self.poll_s)
                for ref in done:
                    i = pending.pop(ref)
                    parts[i] = self._get(ref, slices[i])
                    save_npz(chunk_file(work, slices[i]), parts[i])
                self._show_progress(hooks, slices, parts, names)
                if pending and hooks.stop():
                    raise Interrupted(f"stopped during search; finished chunks kept in {work}")
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
        return merge_results([parts[i] for i in range(len(slices))])

    def _get(self, ref: Any, sl: slice) -> dict[str, np.ndarray]:
        try:
            return self.ray.get(ref)
        except self.ray.exceptions.RayError as err:
            raise RuntimeError(
                f"ray executor: the task of whales {sl.start}..{sl.stop - 1} failed after "
                f"at most {self.max_retries} retries ({type(err).__name__}: {err}); chunks "
                "that finished are kept: fix the cause and rerun with --resume RUN_DIR"
            ) from err

    def _show_progress(self, hooks: Hooks, slices: list[slice], parts: dict,
                       names: dict) -> None:
        try:
            snap = self.ray.get(self._tracker.snapshot.remote(), timeout=5)
        except Exception:  # noqa: BLE001  (progress is best-effort display)
            return
        fr = []
        for i, sl in enumerate(slices):
            k = sl.stop - sl.start
            got = snap.get(names[i]) or []
            fr += [1.0] * k if i in parts else (got if len(got) == k else [0.0] * k)
        hooks.progress(np.asarray(fr))


def eid_short(work: Path) -> str:
    """The first 8 characters of an evaluation's id (its work dir's name)."""
    return work.name[:8]
