"""Real TORCS: the pipeline's smoke preset with --backend torcs (about a minute)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401

pytestmark = torcs_marks(600)


def test_smoke_preset_on_real_torcs(tmp_path):
    run_dir = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, "-m", "woa_jax.run", "--preset", "smoke", "--backend", "torcs",
         "--no-progress", "--no-calibrate", "--run-dir", str(run_dir)],
        capture_output=True, text=True, timeout=540,
    )
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    assert "backend torcs" in res.stdout
    assert (run_dir / "report.md").exists()
    final = json.loads((run_dir / "final.json").read_text())
    for hp_set in final.values():
        for r in hp_set["runs"]:
            steps = r["train"]["episode_steps"]
            assert len(steps) == r["train"]["episodes"] and all(s > 0 for s in steps)
            assert r["train"]["status"] == "ok"
    # what the TORCS processes did is recorded and reported
    pools = json.loads((run_dir / "result.json").read_text())["torcs_pools"]
    assert sum(c["episodes"] for c in pools.values()) > 0
    assert all(c["faults_detected"] == 0 for c in pools.values())
    assert "## TORCS processes (this session)" in (run_dir / "report.md").read_text()
    # the step mode the run used is resolved at the root and recorded, as is the lane group
    import tomllib

    from torcs_bridge.batch_env import default_step_mode

    stored = tomllib.loads((run_dir / "config.toml").read_text())
    assert stored["torcs_step_mode"] == default_step_mode() and stored["lane_group"] == -1
