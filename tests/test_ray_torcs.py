"""`--backend torcs --executor ray`: each task drives its whales' own TORCS instances on its
worker (here: 2 tasks of one whale on a local Ray); the smoke run completes end to end."""

from __future__ import annotations

import json
import math

import pytest

pytest.importorskip("ray", reason='ray is not installed: pip install ".[ray]"')

from tests.test_ray_cli import _cli  # noqa: E402
from woa_jax.experiment import config as C  # noqa: E402


@pytest.mark.torcs
@pytest.mark.slow
def test_torcs_search_on_ray_workers(tmp_path):
    import torcs_bridge

    try:
        torcs_bridge.check_installed()
    except Exception as err:  # noqa: BLE001
        pytest.skip(f"TORCS or the robot missing: {err}")
    d = tmp_path / "run"
    p = _cli(["--backend", "torcs", "--executor", "ray", "--ray-chunk-size", "1",
              "--run-dir", str(d)])
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-3000:]
    recs = json.loads((d / "result.json").read_text())["records"]
    assert [r["whale"] for r in recs] == [0, 1]
    assert all(r["retries"] == 0 and math.isfinite(r["fitness"]) for r in recs)
    smoke = C.resolve("smoke")
    assert all(r["episodes"] == smoke.episodes for r in recs)
    assert all(0 < r["env_steps"] <= smoke.episodes * smoke.max_steps for r in recs)
