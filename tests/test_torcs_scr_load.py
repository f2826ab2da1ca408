"""Real TORCS in SCR timing on a busy machine: with a load generator keeping every core busy,
at least 9 of 10 gym-env episodes stay valid (client timeouts within the default limit)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge.gym_env import TorcsEnv

pytestmark = torcs_marks(300)

EPISODES, STEPS = 10, 300
# a busy loop that ends with the test process (when it is re-parented)
BUSY = "import os\nparent = os.getppid()\nwhile os.getppid() == parent:\n    pass"


def _policy(obs: np.ndarray) -> np.ndarray:
    """Steer back to the axis, light throttle (as test_torcs_env's axis_policy)."""
    steer = float(np.clip(obs[0] * 10.0 - obs[20] * 0.1, -1.0, 1.0))
    return np.array([steer, 0.4, 0.0], np.float32)


def test_scr_mode_episodes_stay_valid_with_every_core_busy():
    load = [subprocess.Popen([sys.executable, "-c", BUSY]) for _ in range(os.cpu_count() or 2)]
    env, results = None, []
    try:
        env = TorcsEnv(track="aalborg", mode="scr", max_steps=STEPS)
        for _ in range(EPISODES):
            obs, _ = env.reset()
            steps, done, info = 0, False, {}
            while not done:
                obs, _, te, tr, info = env.step(_policy(obs))
                steps, done = steps + 1, te or tr
            results.append((steps, info["invalid"], env.pool.slots[0].core[30]))
    finally:
        if env is not None:
            env.close()
        for p in load:
            p.kill()
            p.wait()
    valid = sum(not inv for _, inv, _ in results)
    print(f"\n{valid} of {EPISODES} valid; (steps, invalid, client timeouts): {results}")
    assert all(steps == STEPS for steps, inv, _ in results if not inv)
    assert valid >= 9
