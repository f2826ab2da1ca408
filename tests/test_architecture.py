"""The dependency direction of docs (import-linter) and the lint rules hold on the tree."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _tool(name: str) -> str:
    path = shutil.which(name) or str(Path(sys.executable).with_name(name))
    if not Path(path).exists():
        pytest.fail(f"{name} is not installed: pip install -e '.[test]'")
    return path


def test_import_contracts_hold():
    proc = subprocess.run(
        [_tool("lint-imports"), "--no-cache"], cwd=ROOT, capture_output=True, text=True
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "broken" not in proc.stdout.split("Contracts:")[-1].split("kept")[0]


def test_ruff_clean():
    proc = subprocess.run(
        [_tool("ruff"), "check", "woa_jax", "ddpg_jax", "sim_track", "torcs_bridge",
         "benchmarks", "tests"],
        cwd=ROOT, capture_output=True, text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


# The root's runtime resolution and torcs_bridge's install and paths: the only modules of the
# packages that may read (or set) environment variables
ENV_ALLOWED = {"woa_jax/run.py", "woa_jax/experiment/cli.py", "woa_jax/experiment/runtime.py",
               "torcs_bridge/install.py", "torcs_bridge/paths.py"}
ENV_READS = ("os.environ", "getenv", "os.putenv", "from os import environ")


def test_nothing_below_the_root_reads_the_environment():
    found = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
             for pkg in ("woa_jax", "ddpg_jax", "sim_track", "torcs_bridge")
             for p in sorted((ROOT / pkg).rglob("*.py"))
             if str(p.relative_to(ROOT)) not in ENV_ALLOWED
             for i, line in enumerate(p.read_text().splitlines(), 1)
             if any(s in line for s in ENV_READS)]
    assert not found, "environment read below the root:\n" + "\n".join(found)
    for name in sorted(ENV_ALLOWED):  # the list names files that exist
        assert (ROOT / name).is_file(), name


def test_no_module_switches_matplotlibs_backend():
    found = [str(p.relative_to(ROOT)) for pkg in ("woa_jax", "ddpg_jax", "sim_track",
                                                  "torcs_bridge")
             for p in sorted((ROOT / pkg).rglob("*.py")) if "matplotlib.use(" in p.read_text()]
    assert not found, found
