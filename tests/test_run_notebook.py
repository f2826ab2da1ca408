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
