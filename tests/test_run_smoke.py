"""The smoke preset end to end in a subprocess (`python -m woa_jax.run --preset smoke`),
with every artefact checked: files present, tables filled, PNGs non-empty, JSON loads."""

from __future__ import annotations

import csv
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import pytest

from ddpg_jax import HP_NAMES
from woa_jax.experiment import config as C

# a compile cache shared by this session's subprocesses (results do not depend on it)
CACHE = os.environ.get("WOA_JAX_COMPILE_CACHE") or str(
    Path(tempfile.gettempdir()) / "woa_jax_test_xla_cache")


def run_cli(args: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the CLI in a fresh Python process."""
    env = {**os.environ, "WOA_JAX_COMPILE_CACHE": CACHE}
    return subprocess.run([sys.executable, "-m", "woa_jax.run", *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    d = tmp_path_factory.mktemp("smoke") / "run"
    t0 = time.monotonic()
    p = run_cli(["--preset", "smoke", "--run-dir", str(d), "--no-progress"])
    wall = time.monotonic() - t0
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-4000:]
    print(f"smoke preset wall time: {wall:.1f} s (load {os.getloadavg()[0]:.1f})")
    return d, p, wall


ARTEFACTS = ["report.md", "config.toml", "result.json", "search.json", "final.json",
             "table5.md", "table5.csv", "table6.md", "table6.csv", "whales.json", "whales.csv",
             "fig4_train_reward.png", "fig5_train_steps.png", "fig7_validation.png",
             "convergence.png", "whale_positions.png"]


def test_all_artefacts_present(smoke):
    d, _, _ = smoke
    for name in ARTEFACTS:
        assert (d / name).is_file() and (d / name).stat().st_size > 0, name


def test_budget_calibration_and_summary_printed(smoke):
    _, p, _ = smoke
    assert "trainings: 2 in the search (2 whales x 1 iterations) + 2 final" in p.stdout
    assert "env steps <=" in p.stdout and "agent updates <=" in p.stdout
    assert "calibration" in p.stdout and "estimated time <=" in p.stdout
    assert "best whale: fitness" in p.stdout and "report:" in p.stdout
    assert "trainings | best" in p.stderr  # progress log lines (not a terminal)


def test_json_loads_and_is_consistent(smoke):
    d, _, _ = smoke
    result = json.loads((d / "result.json").read_text())
    whales = json.loads((d / "whales.json").read_text())
    assert len(whales) == 2 and whales == result["records"]
    for w in whales:
        assert tuple(w["hparams"]) == HP_NAMES
        assert w["status"] in ("ok", "diverged")
        assert len(w["episode_reward"]) == w["episodes"] == len(w["episode_steps"])
        assert sum(w["episode_steps"]) == w["env_steps"]
        if w["status"] == "ok":
            assert w["fitness"] == pytest.approx(sum(w["episode_reward"]), rel=1e-4, abs=1e-2)
    for which in ("optimised", "reference"):
        runs = result["final"][which]["runs"]
        assert len(runs) == 1 and len(runs[0]["validation"]["episode_reward"]) == 2
    assert result["final"]["reference"]["hparams"]["batch_size"] == 64
    assert result["search"]["best_values"] == result["final"]["optimised"]["hparams"] or all(
        math.isclose(result["search"]["best_values"][k], v, rel_tol=1e-6)
        for k, v in result["final"]["optimised"]["hparams"].items())
    for k in ("python", "jax", "cpu count", "git commit"):
        assert result["machine"][k]
    assert result["seeds"]["master seed"] == "0"


def _no_nan(name):
    raise ValueError(f"not strict JSON: {name}")


def test_every_json_file_is_strict(smoke):
    """null, not NaN or Infinity: every JSON file of the run parses with a strict parser."""
    d, _, _ = smoke
    files = sorted(d.rglob("*.json"))
    assert {"result.json", "whales.json", "stats.json", "timing.json"} <= {f.name for f in files}
    for f in files:
        json.loads(f.read_text(), parse_constant=_no_nan)


def test_tables_filled(smoke):
    d, _, _ = smoke
    t5 = list(csv.reader((d / "table5.csv").open()))
    assert len(t5) == 6 and t5[0][:3] == ["hyperparameter", "Reference value", "Optimized value"]
    for row in t5[1:]:
        assert row[1] and row[2] and float(row[1]) > 0 or row[0] == "γ"
    t6 = list(csv.DictReader((d / "table6.csv").open()))
    assert [r["Hyperparameter set"] for r in t6] == ["reference", "optimised"]
    for r in t6:
        for k, v in r.items():
            if k != "Hyperparameter set":
                assert math.isfinite(float(v)), (k, v)
    assert (d / "table6.md").read_text().count("\n") == 4


def test_pngs_non_empty(smoke):
    d, _, _ = smoke
    for name in ARTEFACTS:
        if name.endswith(".png"):
            data = (d / name).read_bytes()
            assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5_000, name


def test_report_ties_it_together(smoke):
    d, _, _ = smoke
    text = (d / "report.md").read_text()
    for s in ("Table 5", "Table 6", "## Seeds", "## Versions and machine", "Wall time",
              "--preset smoke"):
        assert s in text, s
    for name in ARTEFACTS:
        if name.endswith(".png"):
            assert f"]({name})" in text


def test_resolved_config_written(smoke):
    d, _, _ = smoke
    stored = tomllib.loads((d / "config.toml").read_text())
    # the runtime choices, resolved by the command line: the numbers, not "auto"
    here = {k: stored[k] for k in C.RUNTIME_KEYS}
    assert here["platform"] and here["lane_group"] != 0 and here["deterministic"] is True
    assert here["compile_cache"] == CACHE and here["torcs_step_mode"] == ""
    assert C.resolve(None, stored) == C.resolve("smoke", {"progress": False, **here})
    assert C.diff(stored, C.resolve("smoke", here).to_dict()) == []


def test_smoke_reruns_as_a_resume_without_training(smoke):
    d, _, _ = smoke
    before = (d / "result.json").read_text()
    p = run_cli(["--resume", str(d), "--no-progress", "--no-calibrate"])
    assert p.returncode == 0, p.stderr[-3000:]
    after = json.loads((d / "result.json").read_text())
    old = json.loads(before)
    for k in ("search", "records", "final"):
        assert after[k] == old[k]


# ---- kill-and-resume: SIGKILL mid-training, SIGINT mid-training, resume: bitwise equal ----

def _start(args: list[str]) -> subprocess.Popen:
    env = {**os.environ, "WOA_JAX_COMPILE_CACHE": CACHE}
    return subprocess.Popen([sys.executable, "-m", "woa_jax.run", *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)


def _nth_checkpoint(pattern: str, run_dir: Path, n: int):
    """A condition: the n-th distinct write of a file matching pattern has been seen."""
    seen: set[int] = set()

    def cond() -> bool:
        for f in run_dir.glob(pattern):
            try:
                seen.add(f.stat().st_ino)  # os.replace: every checkpoint is a new inode
            except FileNotFoundError:
                pass
        return len(seen) >= n

    return cond


def _wait_for(p: subprocess.Popen, cond, timeout: float = 300) -> bool:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if cond():
            return True
        if p.poll() is not None:
            return False
        time.sleep(0.005)
    raise TimeoutError("condition not reached")


def _comparable(d: Path) -> dict:
    r = json.loads((d / "result.json").read_text())
    return {k: r[k] for k in ("search", "records", "final")}


def test_kill_and_resume_is_bitwise_equal(tmp_path):
    # longer trainings than the smoke preset's (40 episodes), so that with a warm compile
    # cache on an idle machine a training still lasts long enough for the kills to land
    args = ["--preset", "smoke", "--episodes", "40", "--no-calibrate", "--no-progress"]
    a, b = tmp_path / "a", tmp_path / "b"
    ref = run_cli([*args, "--run-dir", str(a)])
    assert ref.returncode == 0, ref.stderr[-3000:]
    # 1) SIGKILL in the search, once learning has started (3rd chunk checkpoint: past warm-up)
    p = _start([*args, "--run-dir", str(b)])
    killed_mid = _wait_for(p, _nth_checkpoint("evals/*/state.msgpack", b, 3))
    assert killed_mid, "the run ended before the kill could land"
    os.killpg(p.pid, signal.SIGKILL)
    p.communicate()
    assert p.returncode == -signal.SIGKILL and not (b / "result.json").exists()
    # 2) resume; SIGINT in the final training, past warm-up: clean stop with a checkpoint
    p = _start(["--resume", str(b), "--no-calibrate", "--no-progress"])
    stopped_mid = _wait_for(p, _nth_checkpoint("final/state.msgpack", b, 3))
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=300)
    if stopped_mid:
        assert p.returncode == 130, err[-3000:]
        assert "resume with: python -m woa_jax.run --resume" in err
        assert (b / "final" / "state.msgpack").exists() and not (b / "final.json").exists()
    # 3) resume to the end
    p = run_cli(["--resume", str(b), "--no-calibrate", "--no-progress"])
    assert p.returncode == 0, p.stderr[-3000:]
    assert _comparable(a) == _comparable(b)
    assert (a / "whales.json").read_bytes() == (b / "whales.json").read_bytes()
    assert (a / "final" / "actors.msgpack").read_bytes() == \
        (b / "final" / "actors.msgpack").read_bytes()
    assert not list(b.glob("evals/*/state.msgpack"))
    assert stopped_mid, "the SIGINT landed after the final training had ended"


# ---- Ctrl-C during the calibration's and the search's compile, and a second Ctrl-C ----

def _start_logged(args: list[str], tmp: Path) -> tuple[subprocess.Popen, Path, Path]:
    """The CLI with stdout and stderr in files (read while it runs); no compile cache, so a
    compile lasts long enough (tens of seconds) for a signal to land in it."""
    out, err = tmp / "stdout", tmp / "stderr"
    p = subprocess.Popen([sys.executable, "-m", "woa_jax.run", *args, "--compile-cache", "off"],
                         stdout=out.open("w"), stderr=err.open("w"), start_new_session=True)
    return p, out, err


def _until(p: subprocess.Popen, path: Path, text: str, timeout: float = 300) -> float:
    """Wait until `text` is in the file at path (the process still running); the time."""
    t0 = time.monotonic()
    while text not in path.read_text():
        assert p.poll() is None, f"ended before {text!r}: {path.read_text()[-2000:]}"
        assert time.monotonic() - t0 < timeout, f"no {text!r} in {timeout} s"
        time.sleep(0.05)
    return time.monotonic()


NOTICE = "Ctrl-C: stopping after the current chunk with a checkpoint"


def _last_line(err: Path) -> str:
    text = err.read_text()
    assert "Traceback" not in text, text[-3000:]
    return text.strip().splitlines()[-1]


@pytest.mark.slow  # a cold compile (a minute on a 2-core CPU)
def test_ctrl_c_in_the_calibration_stops_cleanly_with_one_line(tmp_path):
    d = tmp_path / "run"
    p, out, err = _start_logged(["--preset", "smoke", "--run-dir", str(d), "--no-progress"],
                                tmp_path)
    _until(p, out, "warm-up")  # the budget's last line: the calibration compiles now
    p.send_signal(signal.SIGINT)
    t_sig = time.monotonic()
    seen = _until(p, err, NOTICE, timeout=10)  # at once, though XLA is compiling
    assert seen - t_sig < 5
    assert p.wait(timeout=600) == 130
    last = _last_line(err)
    assert last.startswith("interrupted: stopped during the calibration"), last
    assert last.endswith(f"resume with: python -m woa_jax.run --resume {d}")
    assert "calibration (" not in out.read_text() and not (d / "evals").exists()


@pytest.mark.slow  # two cold compiles
def test_ctrl_c_in_the_search_compile_checkpoints_and_a_second_stops_at_once(tmp_path):
    d = tmp_path / "run"
    args = ["--preset", "smoke", "--episodes", "40", "--no-calibrate", "--no-progress"]
    p, out, err = _start_logged([*args, "--run-dir", str(d)], tmp_path)
    _until(p, err, "compiling the search training program")
    p.send_signal(signal.SIGINT)
    _until(p, err, NOTICE, timeout=10)
    assert p.wait(timeout=600) == 130
    last = _last_line(err)
    assert last.startswith("interrupted: stopped during search; checkpoint in"), last
    assert list(d.glob("evals/*/state.msgpack"))  # the chunk's checkpoint
    # resume, and press Ctrl-C twice while the final training compiles: it ends at once
    (tmp_path / "second").mkdir()
    p, out, err = _start_logged(["--resume", str(d), "--no-calibrate", "--no-progress"],
                                tmp_path / "second")
    _until(p, err, "compiling the search training program")
    p.send_signal(signal.SIGINT)
    _until(p, err, NOTICE, timeout=10)
    p.send_signal(signal.SIGINT)
    t_sig = time.monotonic()
    assert p.wait(timeout=30) == 130
    assert time.monotonic() - t_sig < 10  # not at the end of the compile
    last = _last_line(err)
    assert last.startswith("interrupted: stopped at once by a second Ctrl-C"), last
    assert last.endswith(f"--resume {d}")
