"""`--executor ray` without Ray installed fails early with the install command (simulated by
hiding the `ray` module); the executor options are checked. Needs no Ray."""

from __future__ import annotations

import sys

import pytest

from woa_jax.experiment import cli as run
from woa_jax.experiment import executors as X
from woa_jax.experiment.executors import chunks as K


@pytest.fixture
def no_ray(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError


def test_make_executor_without_ray_names_the_install_command(no_ray):
    with pytest.raises(X.ExecutorError) as e:
        X.make_executor("ray")
    msg = str(e.value)
    assert 'pip install ".[ray]"' in msg and "option 'executor'" in msg
    assert "--executor local" in msg


def test_cli_executor_ray_without_ray_fails_before_training(no_ray, tmp_path, capsys):
    run_dir = tmp_path / "run"
    rc = run.main(["--preset", "smoke", "--executor", "ray", "--run-dir", str(run_dir),
                   "--no-calibrate", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2
    assert 'pip install ".[ray]"' in err, err
    assert not run_dir.exists()  # nothing was started


def test_local_executor_needs_no_ray(no_ray):
    assert isinstance(X.make_executor("local"), X.LocalExecutor)


@pytest.mark.parametrize("kw, words", [
    (dict(name="dask"), ["option 'executor'", "allowed: local, ray"]),
])
def test_bad_executor_name(kw, words):
    with pytest.raises(X.ExecutorError) as e:
        X.make_executor(**kw)
    for w in words:
        assert w in str(e.value)


def test_chunk_slices_cover_every_whale_once():
    for n in range(1, 10):
        for size in range(1, n + 2):
            sl = K.chunk_slices(n, size)
            idx = [i for s in sl for i in range(s.start, s.stop)]
            assert idx == list(range(n))
            assert all(0 < s.stop - s.start <= size for s in sl)
    assert K.balanced_chunk_size(8, 2) == 4 and K.balanced_chunk_size(3, 2) == 2
    assert K.balanced_chunk_size(8, 4, lane_group=4) == 4  # rounded up to whole groups
    assert K.balanced_chunk_size(9, 2, lane_group=2) == 6
    assert K.balanced_chunk_size(8, 8, lane_group=1) == 1
    for group in (None, 1, 2, 4):
        assert K.bitwise_chunking(4, K.chunk_slices(4, 4), group)  # one chunk: always
    assert not K.bitwise_chunking(4, K.chunk_slices(4, 2), None)  # no groups: one chunk only
    assert K.bitwise_chunking(4, K.chunk_slices(4, 2), 2)
    assert K.bitwise_chunking(5, K.chunk_slices(5, 4), 2)  # chunks start at 0 and 4
    assert not K.bitwise_chunking(4, K.chunk_slices(4, 2), 4)
    assert not K.bitwise_chunking(6, K.chunk_slices(6, 3), 2)
    with pytest.raises(X.ExecutorError, match="chunk_size"):
        K.chunk_slices(4, 0)


def test_the_ray_executor_sends_the_trainers_whale_keys():
    """The executors split a job's key with the trainer's own `whale_keys` (one helper)."""
    from ddpg_jax import train
    from woa_jax.experiment.executors import ray_executor

    assert ray_executor.whale_keys is train.whale_keys
