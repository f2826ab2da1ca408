"""The public entry points are plain functions with their own signatures and docstrings,
and the optimiser library loads nothing of the application (issue 15)."""

import inspect
import pydoc
import subprocess
import sys

import ddpg_jax
import woa_jax
from woa_jax.search import optimize

OPTIMIZE_KEYWORDS = ("n_whales", "n_iterations", "seed", "maximize", "variant", "backend",
                     "fitness_with_key", "run_dir", "on_iteration", "optimizer", "encoding")


def test_optimize_is_a_plain_function_with_its_own_signature():
    assert inspect.isfunction(woa_jax.optimize) and woa_jax.optimize is optimize
    params = inspect.signature(woa_jax.optimize).parameters
    assert list(params)[:2] == ["fitness_fn", "space"]
    for name in OPTIMIZE_KEYWORDS:
        assert params[name].kind is inspect.Parameter.KEYWORD_ONLY, name
    doc = inspect.getdoc(woa_jax.optimize)
    assert doc.startswith("Run the Whale Optimization Algorithm")
    assert "fitness_fn" in pydoc.render_doc(woa_jax.optimize)  # what help() shows


def test_make_train_has_its_own_signature_and_docstring():
    assert not hasattr(ddpg_jax.make_train, "__wrapped__")
    params = inspect.signature(ddpg_jax.make_train).parameters
    assert list(params) == ["config", "benv", "env_params"]
    assert inspect.getdoc(ddpg_jax.make_train).startswith("Build the population trainer")
    assert inspect.getdoc(ddpg_jax.make_train) != inspect.getdoc(ddpg_jax.Trainer)


def test_the_optimiser_library_loads_no_application():
    code = ("import sys, woa_jax, woa_jax.testfunctions, woa_jax.checkpoint\n"
            "bad = sorted(m for m in sys.modules if m.split('.')[0] in "
            "('ddpg_jax', 'sim_track', 'torcs_bridge') or m.startswith('woa_jax.experiment'))\n"
            "assert not bad, bad")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
