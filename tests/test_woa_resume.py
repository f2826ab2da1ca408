"""Kill a checkpointed run with SIGKILL at a random moment, resume it: bitwise identical."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np

CHILD = textwrap.dedent(
    """
    import sys, time
    import jax, numpy as np
    from woa_jax import optimize
    from woa_jax.experiment.hparams import search_space

    def fitness(key, values):
        time.sleep(0.03)
        noise = np.asarray(jax.random.uniform(key, (4,)))
        return -np.abs(values["gamma"] - 0.95) - 1e-3 * values["batch_size"] + 0.01 * noise

    def run(run_dir, out):
        r = optimize(fitness, search_space("wide"), n_whales=4, n_iterations=40, seed=11,
                     backend="host", fitness_with_key=True, run_dir=run_dir)
        arrays = {"positions": r.history.positions, "fitness": r.history.fitness,
                  "leader_position": r.history.leader_position,
                  "leader_fitness": r.history.leader_fitness,
                  "best": np.array([r.best[n] for n in r.best], np.float64),
                  "best_fitness": np.array(r.best_fitness), "n_eval": np.array(r.n_evaluations)}
        np.savez(out, **arrays)

    if __name__ == "__main__":
        run(sys.argv[1] if sys.argv[1] != "-" else None, sys.argv[2])
    """
)


def _start(script: Path, run_dir, out: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.Popen([sys.executable, str(script), str(run_dir), str(out)], env=env,
                            start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)


def _kill_during_iterations(proc, run_dir: Path, rng) -> None:
    ckpt = run_dir / "woa_checkpoint.msgpack"
    deadline = time.monotonic() + 120
    while not ckpt.exists():
        assert proc.poll() is None, proc.stdout.read().decode()
        assert time.monotonic() < deadline, "child never wrote a checkpoint"
        time.sleep(0.01)
    time.sleep(rng.uniform(0.0, 0.5))
    os.killpg(proc.pid, signal.SIGKILL)  # the child's own process group, started by us
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL


def test_sigkill_then_resume_is_bitwise_identical(tmp_path):
    from flax import serialization

    script = tmp_path / "child.py"
    script.write_text(CHILD)
    ref_out, out = tmp_path / "ref.npz", tmp_path / "resumed.npz"
    ref = _start(script, "-", ref_out)  # uninterrupted, no run dir
    run_dir = tmp_path / "run"
    rng = np.random.default_rng(int.from_bytes(os.urandom(4), "little"))
    started_at = []
    for _ in range(2):  # two kills at random moments, each resumed
        proc = _start(script, run_dir, out)
        _kill_during_iterations(proc, run_dir, rng)
        ck = serialization.msgpack_restore((run_dir / "woa_checkpoint.msgpack").read_bytes())
        started_at.append(int(ck["state"]["iteration"]))
    assert not out.exists()
    assert 0 < started_at[0] <= started_at[1] < 40, started_at
    proc = _start(script, run_dir, out)
    assert proc.wait(timeout=300) == 0, proc.stdout.read().decode()
    assert ref.wait(timeout=300) == 0, ref.stdout.read().decode()
    a, b = np.load(ref_out), np.load(out)
    assert set(a.files) == set(b.files)
    for k in a.files:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert int(a["n_eval"]) == 160
