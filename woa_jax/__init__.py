"""woa_jax: the Whale Optimization Algorithm in JAX (space, woa, search, optimizers,
checkpoint, testfunctions); the paper's DDPG experiment is the subpackage `woa_jax.experiment`.

`woa_jax.optimize` is the function `woa_jax.search.optimize`: a whole run over a
`SearchSpace`, on the JAX path or a host ask/tell loop.
"""

from woa_jax.search import (
    BoundWarning,
    History,
    Result,
    cache_info,
    clear_cache,
    make_run,
    optimize,
    run_jax,
)
from woa_jax.space import Integer, LogUniform, SearchSpace, Uniform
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
    "cache_info",
    "clear_cache",
    "make_params",
    "make_run",
    "optimize",
    "run_jax",
    "tell",
]
