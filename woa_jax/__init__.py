"""woa_jax: the Whale Optimization Algorithm in JAX (core: space, woa, optimize, checkpoint).

`woa_jax.optimize` is the module and, called, the function `woa_jax.optimize.optimize`, so
both `from woa_jax import optimize; optimize(f, space)` and `woa_jax.optimize.run_jax` work.
"""

from woa_jax import optimize
from woa_jax.optimize import BoundWarning, History, Result, make_run, run_jax
from woa_jax.space import Integer, LogUniform, SearchSpace, Uniform, preset
from woa_jax.woa import WOAParams, WOAState, ask, init, make_params, tell

__all__ = [
    "BoundWarning",
    "History",
    "Integer",
    "LogUniform",
    "Result",
    "SearchSpace",
    "Uniform",
    "WOAParams",
    "WOAState",
    "ask",
    "init",
    "make_params",
    "make_run",
    "optimize",
    "preset",
    "run_jax",
    "tell",
]
