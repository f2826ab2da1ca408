"""Real TORCS: a driver process killed (SIGKILL or SIGTERM) leaves no TORCS process behind
for more than a few seconds, and no scratch dir after the next start."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge.launcher import _start_time
from torcs_bridge.pool import TorcsPool

pytestmark = torcs_marks(120)

# a small pool (2 cars, each with a spare started ahead) that drives, reports, then waits
DRIVER = """
import json, time
import numpy as np
from torcs_bridge.pool import EpisodeRules, TorcsPool
pool = TorcsPool(2)
pool.reset("aalborg", EpisodeRules(max_steps=10_000))
for _ in range(20):
    pool.step(np.array([[0.0, 0.3, 0.0]] * 2))
procs = [p for s in pool.slots for p in (s.proc, s.spare) if p is not None]
print(json.dumps({"pids": [p.proc.pid for p in procs],
                  "scratch": [str(p.scratch) for p in procs]}), flush=True)
time.sleep(600)
"""
GRACE_S = 3.0


def _running(pids: list[int]) -> list[int]:
    return [p for p in pids if _start_time(p) is not None]


@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_killed_driver_leaves_no_torcs_and_no_scratch(sig):
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], stdout=subprocess.PIPE,
                              cwd=Path(__file__).resolve().parents[1])
    try:
        report = json.loads(driver.stdout.readline())
    finally:
        if driver.poll() is None:
            driver.send_signal(sig)
        driver.wait(30)
    pids, scratch = report["pids"], [Path(d) for d in report["scratch"]]
    assert len(pids) == 4 and all(d.is_dir() for d in scratch)
    assert driver.returncode == -sig
    killed_at = time.monotonic()
    while _running(pids) and time.monotonic() - killed_at < GRACE_S:
        time.sleep(0.05)
    assert _running(pids) == [], f"TORCS outlived its driver by {GRACE_S} s"
    print(f"\nall {len(pids)} TORCS processes gone "
          f"{time.monotonic() - killed_at:.2f} s after the driver's {sig.name}")
    TorcsPool(1).close()  # the next start cleans up after the dead driver
    assert [d for d in scratch if d.exists()] == []
