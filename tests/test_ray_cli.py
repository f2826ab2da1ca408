"""`python -m woa_jax.run --executor ray` end to end (it starts its own local Ray) against
`--executor local`, in fresh processes: with the default chunking (one whale per task on
2 CPUs) the whole result (search, whale records, final trainings, validation) is bitwise
equal."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

pytest.importorskip("ray", reason='ray is not installed: pip install ".[ray]"')

CACHE = os.environ.get("WOA_JAX_COMPILE_CACHE") or str(
    Path(tempfile.gettempdir()) / "woa_jax_test_xla_cache")


def _cli(args: list[str]) -> subprocess.CompletedProcess:
    env = {**os.environ, "WOA_JAX_COMPILE_CACHE": CACHE}
    return subprocess.run([sys.executable, "-m", "woa_jax.run", "--preset", "smoke",
                           "--no-calibrate", "--no-progress", *args], env=env,
                          capture_output=True, text=True, timeout=600)


def _strip(records):
    return [{k: v for k, v in r.items() if k != "retries"} for r in records]


@pytest.mark.slow
def test_cli_ray_equals_local(tmp_path):
    loc = _cli(["--run-dir", str(tmp_path / "local")])
    assert loc.returncode == 0, loc.stderr[-3000:]
    ray = _cli(["--run-dir", str(tmp_path / "ray"), "--executor", "ray"])
    assert ray.returncode == 0, ray.stderr[-3000:]
    a = json.loads((tmp_path / "local" / "result.json").read_text())
    b = json.loads((tmp_path / "ray" / "result.json").read_text())
    assert all(r["retries"] == 0 for r in b["records"])
    assert _strip(b["records"]) == _strip(a["records"])
    assert b["search"] == a["search"]
    assert b["final"] == a["final"]
    assert "--executor ray" in b["command"]
