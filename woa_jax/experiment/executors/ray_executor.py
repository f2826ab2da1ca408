"""Where a WOA iteration's whale trainings run: here (local) or as Ray tasks (ray).

- ``local``: the whole iteration is one jitted program in this process
  (`Experiment.train`: chunked, checkpointed, resumable mid-training).
- ``ray``: the iteration's whales are split into contiguous chunks; each chunk is one Ray
  task that trains its whales as one jitted program on a worker. A whale gets the same key
  as under ``local`` (the population key split into one key per whale, exactly as
  `ddpg_jax`'s trainer splits it) and the whales of a population never interact. On the JAX
  backend the training program computes the whales in lane groups (``lane_group``, by
  default 1 on a CPU): a whale's numerics depend only on its group, so chunks that start at
  multiples of the group size (the default chunking rounds to them) give results bitwise
  equal to ``local`` on the CPU (tested). Other chunks are other programs (XLA's CPU code
  depends on the vmapped batch width: vectorised sums, FMA contraction): they start equal up
  to float rounding, but training amplifies it into a different, equally valid training
  (docs/notes/issue-7.md); a given chunk size is itself reproducible (bitwise from run to
  run, and after retries and resumes). On the TORCS backend a task
  builds its own batched env on the worker, so its whales drive TORCS instances on the
  worker's node. The WOA state stays on the driver.

Faults: a worker that dies mid-task has its task rerun by Ray (``max_retries``, bounded)
with the same arguments (hyperparameters and keys); each whale's record carries the number
of retries of its task. Every finished chunk is written to ``evals/<id>/chunk_*.npz`` on the
driver as it arrives, so a driver killed mid-iteration resumes (``--resume``) without
redoing the chunks that had finished.

Ray is optional (``pip install ".[ray]"``); it is imported only by `RayExecutor`.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from woa_jax.config import ConfigError

EXECUTORS = ("local", "ray")
# Bitwise equality with the local executor needs the same compiled program: XLA's CPU
# codegen depends on the population size (vectorisation of row sums, FMA contraction), so a
# chunk smaller than the population computes each whale equal only up to float rounding.
RAY_INSTALL = 'pip install ".[ray]"'
HP_ORDER = ("actor_lr", "critic_lr", "gamma", "tau", "batch_size")


class ExecutorError(ConfigError):
    """The executor cannot run here (Ray missing, bad option); the message names the fix."""


class Executor(Protocol):
    """Trains one WOA iteration's whales for an `Experiment` and returns their fitness."""

    def fitness(self, exp: Any, key: Any, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """Train the whales of `values` (arrays [N]) with `key`; accumulated rewards f64[N]."""
        ...

    def close(self) -> None:
        """Release what the executor holds."""
        ...


# ------------------------------------------------------------------------------------------
# pure helpers (shared by both executors and the tests)
# ------------------------------------------------------------------------------------------


def whale_keys(key: Any, n: int) -> np.ndarray:
    """The n per-whale raw keys (uint32 [n, 2]) that `ddpg_jax`'s trainer derives from `key`.

    One key is split into n (as `Trainer.init` does); a batch of n keys is returned as is.
    """
    import jax
    import jax.numpy as jnp

    k = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(k.dtype, jax.dtypes.prng_key):
        k = jax.random.key_data(k)
    if k.ndim == 1:
        k = jax.random.split(k, n)
    if k.shape != (n, 2):
        raise ValueError(f"key: expected one PRNG key or {n} raw keys; got shape {k.shape}")
    return np.asarray(k)


def chunk_slices(n: int, chunk_size: int) -> list[slice]:
    """Contiguous whale slices of at most chunk_size whales (the last one may be shorter)."""
    if chunk_size < 1:
        raise ExecutorError(f"option 'chunk_size': must be >= 1, got {chunk_size}")
    return [slice(i, min(i + chunk_size, n)) for i in range(0, n, chunk_size)]


def balanced_chunk_size(n: int, workers: int, lane_group: int | None = None) -> int:
    """One chunk per worker (ceil(n / workers)), rounded up to a whole number of lane groups."""
    size = max(1, math.ceil(n / max(int(workers), 1)))
    return size if lane_group is None else math.ceil(size / lane_group) * lane_group


def bitwise_chunking(n: int, slices: list[slice], lane_group: int | None) -> bool:
    """True when chunking n whales into `slices` is bitwise the local executor.

    With lane groups of k a whale's numerics depend only on its group, so any chunks that
    start at multiples of k qualify; without groups only one chunk of all n does.
    """
    if len(slices) == 1 and slices[0].stop - slices[0].start == n:
        return True
    return lane_group is not None and all(sl.start % lane_group == 0 for sl in slices)


def take(values: Mapping[str, Any], sl: slice) -> dict[str, np.ndarray]:
    """The whales `sl` of a dict of per-whale arrays."""
    return {k: np.asarray(v)[sl] for k, v in values.items()}


def merge_results(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate per-chunk results (whale axis first) in chunk order."""
    keys = list(parts[0])
    for p in parts[1:]:
        if list(p) != keys:
            raise ValueError(f"chunk results differ in their fields: {list(p)} vs {keys}")
    return {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in keys}


def chunk_file(work_dir: Path, sl: slice) -> Path:
    """Where a finished chunk's results are kept (whales start..stop-1)."""
    return work_dir / f"chunk_{sl.start:04d}-{sl.stop:04d}.npz"


def save_npz(path: Path, d: Mapping[str, np.ndarray]) -> None:
    """Write a dict of arrays as .npz atomically."""
    import io

    from woa_jax.rundir import atomic_write_bytes

    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in d.items()})
    atomic_write_bytes(path, buf.getvalue())


def load_npz(path: Path) -> dict[str, np.ndarray]:
    """Read a dict of arrays from .npz."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


# ------------------------------------------------------------------------------------------
# local: today's path (one vmapped program per iteration, in this process)
# ------------------------------------------------------------------------------------------


class LocalExecutor:
    """The iteration's whales as one vmapped program in this process (the default)."""

    name = "local"

    def fitness(self, exp: Any, key: Any, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """See `Executor.fitness`; `Experiment.train_whales` does the work."""
        return exp.train_whales(key, values)

    def close(self) -> None:
        """Nothing to release."""


# ------------------------------------------------------------------------------------------
# ray: the worker side
# ------------------------------------------------------------------------------------------

_WORKER_ENGINES: dict[str, Any] = {}  # per worker process: config json -> Engine


def _worker_trainer(cfg_dict: dict[str, Any], n: int, max_batch: int) -> Any:
    """The (cached) population trainer of n whales for this config, on this worker."""
    import json

    from woa_jax import config as cfgmod
    from woa_jax import experiment

    tag = json.dumps(cfg_dict, sort_keys=True)
    if tag not in _WORKER_ENGINES:
        cfg = cfgmod.from_dict(cfg_dict)
        experiment.check_backend(cfg.backend)  # TORCS and the robot on this node
        experiment.enable_compile_cache(None)
        _WORKER_ENGINES[tag] = experiment.Engine(cfg)
    return _WORKER_ENGINES[tag].trainer(n, max_batch)


def train_chunk(cfg_dict: dict[str, Any], keys: np.ndarray, values: dict[str, np.ndarray],
                max_batch: int, name: str, tracker: Any = None,
                pid_dir: str | None = None, hold_s: float = 0.0) -> dict[str, np.ndarray]:
    """One Ray task: train a chunk of whales (one vmapped program) to the end.

    Args:
      cfg_dict: the experiment config (`ExperimentConfig.to_dict()`).
      keys: the chunk's per-whale raw keys, uint32 [n, 2] (from `whale_keys`).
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
    import ddpg_jax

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
    hp = ddpg_jax.HParams.create(*(np.asarray(values[k]) for k in HP_ORDER))
    state = trainer.init(np.asarray(keys), hp)
    budget = float(cfg_dict["total_steps"] or cfg_dict["episodes"])
    while not trainer.is_done(state):
        state = trainer.run_chunk(state)
        if tracker is not None:
            p = trainer.progress(state)
            units = p["steps"] if cfg_dict["total_steps"] else p["episodes"]
            frac = np.where(p["finished"] | p["diverged"], 1.0, np.minimum(units / budget, 1.0))
            tracker.report.remote(name, frac.tolist())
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
# ray: the driver side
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


def worker_env() -> dict[str, str]:
    """Environment variables the Ray workers need to compute what this process computes."""
    env = {}
    try:
        import jax

        cache = jax.config.jax_compilation_cache_dir  # this process's (e.g. --compile-cache)
        if cache:
            env["WOA_JAX_COMPILE_CACHE"] = str(cache)
    except (ImportError, AttributeError):
        pass
    for k in ("XLA_FLAGS", "WOA_JAX_COMPILE_CACHE", "JAX_ENABLE_X64", "JAX_PLATFORMS",
              "WOA_TORCS_HOST_CALL"):
        if k in os.environ:
            env[k] = os.environ[k]
    return env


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
    """

    name = "ray"

    def __init__(self, address: str | None = None, chunk_size: int = 0, max_retries: int = 3,
                 cpus_per_task: float = 1.0, pid_dir: str | None = None, hold_s: float = 0.0,
                 poll_s: float = 0.5):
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
                     runtime_env={"env_vars": worker_env()})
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
    def fitness(self, exp: Any, key: Any, values: Mapping[str, np.ndarray]) -> np.ndarray:
        """See `Executor.fitness`: chunks as Ray tasks, results streamed back in order."""
        from woa_jax import experiment

        n = int(np.asarray(values[HP_ORDER[0]]).shape[0])
        eid = experiment.eval_id(key, values)
        work = exp.run_dir / "evals" / eid
        res_file = work / "results.npz"
        t0 = time.monotonic()
        if res_file.exists():
            res = load_npz(res_file)
            exp.progress.add_done(n)
        else:
            res = self._train(exp, key, values, n, work)
            save_npz(res_file, res)
            for p in work.glob("chunk_*.npz"):
                p.unlink()
            exp.progress.add_done(n)
        exp._add_time("search_s", time.monotonic() - t0)
        exp._last_eval = (eid, values, res)
        return np.asarray(res["fitness"], np.float64)

    def _train(self, exp: Any, key: Any, values: Mapping[str, np.ndarray], n: int,
               work: Path) -> dict[str, np.ndarray]:
        from woa_jax import experiment

        ray = self.ray
        self.connect()
        group = experiment.lane_group(exp.cfg)
        size = self.chunk_size or balanced_chunk_size(n, self.workers(), group)
        slices = chunk_slices(n, size)
        if not bitwise_chunking(n, slices, group) and not self._warned:
            self._warned = True
            fix = (f"a multiple of lane_group={group}" if group is not None
                   else f"{n} (one task per iteration)")
            exp.progress.message(
                f"ray executor: {len(slices)} chunks of <= {size} of {n} whales: reproducible "
                "for this chunk size, but not bitwise the local executor (XLA's CPU code "
                "depends on how many whales share a vmapped batch; training amplifies the "
                f"rounding); --ray-chunk-size {fix} is bitwise local; keep the chunk size on "
                "--resume")
        keys = whale_keys(key, n)
        cfg_dict = exp.cfg.to_dict()
        max_batch = exp._search_max_batch()
        parts: dict[int, dict[str, np.ndarray]] = {}
        pending: dict[Any, int] = {}
        task = self._task.options(max_retries=self.max_retries, retry_exceptions=False,
                                  num_cpus=self.cpus_per_task)
        for i, sl in enumerate(slices):
            f = chunk_file(work, sl)
            if f.exists():
                parts[i] = load_npz(f)  # finished before a driver restart
                continue
            name = f"{eid_short(work)}-w{sl.start}-{sl.stop - 1}"
            ref = task.remote(cfg_dict, keys[sl], take(values, sl), max_batch, name,
                              self._tracker, self.pid_dir, self.hold_s)
            pending[ref] = i
        names = {i: f"{eid_short(work)}-w{sl.start}-{sl.stop - 1}" for i, sl in
                 enumerate(slices)}
        try:
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1, timeout=self.poll_s)
                for ref in done:
                    i = pending.pop(ref)
                    parts[i] = self._get(ref, slices[i])
                    save_npz(chunk_file(work, slices[i]), parts[i])
                self._show_progress(exp, slices, parts, names)
                if exp.stop_requested and pending:
                    raise experiment_interrupted(work)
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

    def _show_progress(self, exp: Any, slices: list[slice], parts: dict, names: dict) -> None:
        try:
            snap = self.ray.get(self._tracker.snapshot.remote(), timeout=5)
        except Exception:  # noqa: BLE001  (progress is best-effort display)
            return
        fr = []
        for i, sl in enumerate(slices):
            k = sl.stop - sl.start
            got = snap.get(names[i]) or []
            fr += [1.0] * k if i in parts else (got if len(got) == k else [0.0] * k)
        exp.progress.update(np.asarray(fr))


def eid_short(work: Path) -> str:
    """The first 8 characters of an evaluation's id (its work dir's name)."""
    return work.name[:8]


def experiment_interrupted(work: Path) -> Exception:
    """The experiment's Interrupted error (finished chunks are kept in `work`)."""
    from woa_jax.experiment import Interrupted

    return Interrupted(f"stopped during search; finished chunks kept in {work}")


def make_executor(name: str = "local", address: str | None = None, chunk_size: int = 0,
                  max_retries: int = 3, cpus_per_task: float = 1.0) -> Executor:
    """The executor called `name` (local | ray), with its options; clear errors otherwise."""
    if name == "local":
        return LocalExecutor()
    if name == "ray":
        return RayExecutor(address=address, chunk_size=chunk_size, max_retries=max_retries,
                           cpus_per_task=cpus_per_task)
    raise ExecutorError(f"option 'executor': {name!r} is not allowed; allowed: "
                        f"{', '.join(EXECUTORS)}")


__all__ = ["EXECUTORS", "Executor", "ExecutorError", "LocalExecutor", "RayExecutor",
           "Tracker", "chunk_slices", "make_executor", "merge_results", "train_chunk",
           "whale_keys"]
