"""The Ray executor on a local Ray cluster started here (2 CPUs), smoke preset (2 whales x 1
WOA iteration): one task per iteration and one whale per task (the default on 2 workers,
with the CPU's default lane groups of one whale) are both bitwise the local executor; a
killed worker's task is retried and recorded, and a stopped driver resumes reusing the
chunks that had finished, both bitwise equal to an undisturbed run."""

from __future__ import annotations

import os
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip(
    "ray", reason='ray is not installed: pip install ".[ray]" (CI installs .[test,ray])')

from woa_jax import experiment  # noqa: E402
from woa_jax.experiment import config as C  # noqa: E402
from woa_jax.experiment import runtime, training  # noqa: E402
from woa_jax.experiment.executors import ray_executor as X  # noqa: E402

# a compile cache shared with the other tests' subprocesses and the Ray workers
CACHE = os.environ.get("WOA_JAX_COMPILE_CACHE") or str(
    Path(tempfile.gettempdir()) / "woa_jax_test_xla_cache")


@pytest.fixture(scope="module")
def cluster():
    os.environ.setdefault("WOA_JAX_COMPILE_CACHE", CACHE)
    runtime.enable_compile_cache(CACHE)
    if ray.is_initialized():
        ray.shutdown()
    ray.init(num_cpus=2, include_dashboard=False,
             runtime_env={"env_vars": runtime.worker_env(runtime.resolve(_cfg()))})
    yield
    ray.shutdown()


def _cfg():
    return C.resolve("smoke", {"progress": False, "compile_cache": CACHE})


def _search(run_dir, executor=None, resume=False):
    exp = experiment.Experiment(_cfg(), run_dir=run_dir, executor=executor)
    exp.prepare(resume=resume)
    return exp.search(), exp.all_records()


@pytest.fixture(scope="module")
def local(tmp_path_factory):
    return _search(tmp_path_factory.mktemp("local") / "run")


def _split(rec):
    r = dict(rec)
    retries = r.pop("retries", 0)
    assert isinstance(retries, int) and retries >= 0
    return r, retries


def _same_records(ray_recs, ref_recs):
    """Every field equal, floats exactly (their JSON repr round-trips), retries aside."""
    assert len(ray_recs) == len(ref_recs) == _cfg().n_whales * _cfg().n_iterations
    for r, ref in zip(ray_recs, ref_recs, strict=True):
        assert _split(r)[0] == _split(ref)[0], (r, ref)


def _pids(pid_dir):
    return {p.name: int(p.read_text()) for p in Path(pid_dir).glob("*.pid")}


def test_ray_one_task_per_iteration_is_bitwise_local(cluster, local, tmp_path):
    ex = X.RayExecutor(chunk_size=_cfg().n_whales)
    summary, recs = _search(tmp_path / "run", ex)
    _same_records(recs, local[1])
    assert [r["retries"] for r in recs] == [0, 0]
    assert summary == local[0]  # best values, best fitness, every iteration
    assert np.isfinite(summary["best_fitness"])


@pytest.fixture(scope="module")
def ray_split(cluster, tmp_path_factory):
    """The default chunking on 2 workers: one whale per task; with the tasks' pid files."""
    d = tmp_path_factory.mktemp("ray_split")
    (d / "pids").mkdir()
    ex = X.RayExecutor(chunk_size=0, pid_dir=str(d / "pids"))  # 0: one chunk per worker
    summary, recs = _search(d / "run", ex)
    return summary, recs, d


def test_ray_default_chunks_are_bitwise_local(local, ray_split):
    assert training.lane_group(runtime.resolve(_cfg())) == 1  # the CPU default
    summary, recs, d = ray_split
    names = sorted(_pids(d / "pids"))  # 2 whales on 2 workers: two tasks of one whale
    assert len(names) == 2 and names[0].endswith("-w0-0.0.pid"), names
    assert not list((d / "run" / "evals").glob("*/chunk_*.npz"))  # merged into results.npz
    assert [r["retries"] for r in recs] == [0, 0]
    _same_records(recs, local[1])
    assert summary == local[0]


HOLD_S = 2.0


def _kill_first_attempt(pid_dir, stem, out):
    """Wait for the task `stem`'s first attempt to write its pid, then SIGKILL that worker."""
    t_end = time.monotonic() + 240
    while time.monotonic() < t_end:
        p = [q for q in Path(pid_dir).glob("*.0.pid") if stem in q.name]
        if p and p[0].read_text():
            time.sleep(0.2)  # inside the task (it holds for HOLD_S after writing its pid)
            pid = int(p[0].read_text())
            os.kill(pid, signal.SIGKILL)
            out.append(pid)
            return
        time.sleep(0.05)


def test_killed_worker_is_retried_and_recorded(ray_split, tmp_path):
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    killed: list[int] = []
    th = threading.Thread(target=_kill_first_attempt, args=(pid_dir, "-w0-0.", killed),
                          daemon=True)
    th.start()
    ex = X.RayExecutor(chunk_size=1, max_retries=2, pid_dir=str(pid_dir), hold_s=HOLD_S)
    summary, recs = _search(tmp_path / "run", ex)
    th.join(timeout=5)
    assert killed, "the worker was never killed"
    pids = _pids(pid_dir)
    retry = [v for k, v in pids.items() if "-w0-0.1.pid" in k]
    assert retry and retry[0] != killed[0]  # rerun on a fresh worker process
    assert [r["retries"] for r in recs] == [1, 0]
    _same_records(recs, ray_split[1])  # the rerun computed exactly what it would have
    assert summary == ray_split[0]


def test_stopped_driver_resumes_reusing_finished_chunks(ray_split, tmp_path, monkeypatch):
    run_dir = tmp_path / "run"
    pid_a, pid_b = tmp_path / "a", tmp_path / "b"
    pid_a.mkdir()
    pid_b.mkdir()
    saved = X.save_npz
    current: list = []

    def save_then_stop(path, d):  # the driver "dies" right after the first chunk lands
        saved(path, d)
        if path.name.startswith("chunk_"):
            current[0].stop_requested = True

    monkeypatch.setattr(X, "save_npz", save_then_stop)
    ex = X.RayExecutor(chunk_size=1, cpus_per_task=2, pid_dir=str(pid_a))  # one at a time
    exp = experiment.Experiment(_cfg(), run_dir=run_dir, executor=ex)
    current.append(exp)
    exp.prepare()
    with pytest.raises(experiment.Interrupted):
        exp.search()
    chunks = list((run_dir / "evals").glob("*/chunk_*.npz"))
    assert len(chunks) == 1
    monkeypatch.setattr(X, "save_npz", saved)
    ex2 = X.RayExecutor(chunk_size=1, pid_dir=str(pid_b))
    summary, recs = _search(run_dir, ex2, resume=True)
    assert len(_pids(pid_b)) == 1  # only the unfinished chunk ran again
    done_whale = int(chunks[0].name.split("_")[1].split("-")[0])
    assert not any(f"-w{done_whale}-" in k for k in _pids(pid_b))
    _same_records(recs, ray_split[1])
    assert summary == ray_split[0]
