"""The example notebook (examples/woa_ddpg_quickstart.ipynb) executes without error (nbclient):
`optimize` on a benchmark function and the protocol on the smoke budget."""

from __future__ import annotations

from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parent.parent / "examples" / "woa_ddpg_quickstart.ipynb"


def test_example_notebook_executes(tmp_path, monkeypatch):
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    from tests.test_run_smoke import CACHE

    # the kernel inherits these: the CLI's deterministic CPU flag and the tests' compile cache
    # (the notebook's smoke programs are then those of the smoke test: compiled once)
    from woa_jax.experiment.runtime import DETERMINISTIC_CPU_FLAG

    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("WOA_JAX_COMPILE_CACHE", CACHE)
    monkeypatch.setenv("XLA_FLAGS", DETERMINISTIC_CPU_FLAG)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                      for o in c.get("outputs", []))
    assert "WOA best fitness" in outputs  # optimize's summary
    assert "| Hyperparameter set |" in outputs  # Table 6 of the smoke protocol run
    assert "table5.md" in outputs and "fig7_validation.png" in outputs
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors


def _python(code: str, tmp_path) -> list[str]:
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}  # a fresh kernel's
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=300, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.split()


def test_the_notebook_entry_point_computes_as_the_command_line(tmp_path):
    """`Experiment` (so `run_experiment`, `make_ddpg_fitness`) applies the deterministic CPU
    flag before JAX starts, and records the same runtime as `python -m woa_jax.run`."""
    code = (
        "import os, warnings, jax\n"
        "warnings.simplefilter('error', RuntimeWarning)\n"
        "from woa_jax.experiment import Experiment, config\n"
        "from woa_jax.experiment.runtime import DETERMINISTIC_CPU_FLAG\n"
        "exp = Experiment(config.resolve('smoke'), run_dir='nb')\n"
        "print(exp.cfg.deterministic, exp.cfg.platform, exp.cfg.lane_group,\n"
        "      DETERMINISTIC_CPU_FLAG in os.environ['XLA_FLAGS'])\n")
    nb = _python(code, tmp_path)
    assert nb[0] == "True" and nb[3] == "True"
    out = " ".join(_python(
        "import sys; from woa_jax.run import console_main; sys.argv = ['woa-jax', '--preset', "
        "'smoke', '--dry-run', '--run-dir', 'cli']; sys.exit(console_main())", tmp_path))
    assert "deterministic = true" in out and f'platform = "{nb[1]}"' in out
    assert f"lane_group = {nb[2]}" in out


def test_a_notebook_whose_jax_already_runs_is_told_and_records_it(tmp_path):
    code = (
        "import warnings\n"
        "import jax.numpy as jnp\n"
        "jnp.zeros(1).block_until_ready()  # JAX's backend starts without the flag\n"
        "from woa_jax.experiment import Experiment, config, runtime\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    exp = Experiment(config.resolve('smoke'), run_dir='nb')\n"
        "told = [str(x.message) for x in w if issubclass(x.category, RuntimeWarning)]\n"
        "print(exp.cfg.deterministic, any('cannot be applied' in t and 'python -m' in t\n"
        "                                 for t in told))\n"
        "try:  # a resolved config that computes with the flag cannot run here\n"
        "    runtime.resolve(exp.cfg.replace(deterministic=True))\n"
        "except config.ConfigError as err:\n"
        "    print('refused', \"option 'deterministic'\" in str(err))\n")
    assert _python(code, tmp_path) == ["False", "True", "refused", "True"]
