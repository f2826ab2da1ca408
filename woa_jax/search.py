"""`optimize()`: a whole WOA run over a `SearchSpace`, on the JAX path or a host ask/tell loop.

Keys: `PRNGKey(seed)` splits into (init_key, loop_key); iteration t uses
`iteration_keys(loop_key, t) = split(fold_in(loop_key, t), 3)` -> (ask, tell, fitness) keys,
the same on both paths and after a resume, so the same seed and the same fitness values
give bit-identical runs whichever path runs them.

Compiled runs are cached in the process, keyed by the settings that fix the program: the
fitness function's identity, the search space (names, kinds, bounds: its decode is traced
into the run), n_whales, n_iterations, variant, maximize, fitness_with_key, the encoding and
the dtype;
the whole-run scan and the per-iteration step (run_dir / on_iteration) are built lazily in
the same entry. So a second `optimize(f, space, ...)` with the same `f` neither re-traces
`f` nor recompiles, whatever the seed; another function object recompiles, and that
includes a new `lambda` (or closure) written at each call: pass the same function to reuse
the compiled run. The cache holds the fitness weakly where Python can (a bound method by its
object and function), and at most `CACHE_SIZE` entries; like `jax.jit`, it freezes what `f`
read from Python state when it was traced, so call `clear_cache()` after changing such
state. The result is decoded with NumPy (`SearchSpace.decode` on NumPy input), not jitted.

Across processes, JAX's persistent compilation cache saves most of the first call's
compile. The library does not switch it on (no global `jax.config` below the application
root); an application does that once at its root (the experiment: `--compile-cache DIR`), a
notebook with

    jax.config.update("jax_compilation_cache_dir", "/path/to/cache")
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)  # keep small ones too
"""

from __future__ import annotations

import inspect
import warnings
import weakref
from collections import OrderedDict
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, struct

from woa_jax import checkpoint, optimizers, woa
from woa_jax.optimizers import iteration_keys, score, seed_keys
from woa_jax.space import Integer, SearchSpace

BACKENDS = ("auto", "jax", "host")
ENCODINGS = ("unit", "centred")  # WOA's box: [0, 1]^D (default) or [-1, 1]^D
BOUND_TOL = 0.01
CACHE_SIZE = 64  # compiled-run cache entries kept (least recently used dropped first)
DTYPE = jnp.float32  # positions and scores of `optimize`'s runs


class BoundWarning(UserWarning):
    """The best point lies within 1 % of a search bound: the range may be too narrow."""


@struct.dataclass
class Trace:
    """Per-iteration record of a run (leading axis: iteration)."""

    positions: jax.Array  # f32[T, N, D] evaluated positions (in the optimiser's box)
    fitness: jax.Array  # f32[T, N] their fitness as returned (NaN kept)
    leader_position: jax.Array  # f32[T, D] leader after the iteration
    leader_score: jax.Array  # f32[T] its score (minimised; +inf: none yet)


def make_step(box_fitness: Callable, params: woa.WOAParams, *, fitness_with_key: bool = False):
    """One iteration (ask, evaluate, tell) as a pure function step(state, loop_key, t).

    `box_fitness(x)` (or `box_fitness(key, x)` with `fitness_with_key`) maps f32[N, D]
    positions in the box to fitness [N].
    """

    def step(state: woa.WOAState, loop_key: jax.Array, t) -> tuple[woa.WOAState, Trace]:
        ask_key, tell_key, fit_key = iteration_keys(loop_key, t)
        x, state = woa.ask(ask_key, state, params)
        f = box_fitness(fit_key, x) if fitness_with_key else box_fitness(x)
        f = jnp.asarray(f, params.lower.dtype).reshape(params.n_whales)
        state = woa.tell(tell_key, x, f, state, params)
        return state, Trace(x, f, state.leader_position, state.leader_score)

    return step


def make_run(box_fitness: Callable, params: woa.WOAParams, *, fitness_with_key: bool = False):
    """A pure `run(key) -> (final WOAState, Trace)`: the whole run as one `lax.scan`.

    jit it, or vmap it over keys for many seeds: `jax.jit(jax.vmap(make_run(f, p)))(keys)`.
    Makes `params.n_iterations * params.n_whales` fitness evaluations (iteration 0 evaluates
    the initial population). See `woa_jax.woa` for the variant and equations (Eq. 1-8).
    """
    step = make_step(box_fitness, params, fitness_with_key=fitness_with_key)

    def run(key: jax.Array) -> tuple[woa.WOAState, Trace]:
        init_key, loop_key = jax.random.split(key)
        state = woa.init(init_key, params)
        return jax.lax.scan(
            lambda s, t: step(s, loop_key, t), state, jnp.arange(params.n_iterations)
        )

    return run


def run_jax(
    key: jax.Array, box_fitness: Callable, params: woa.WOAParams, *, fitness_with_key: bool = False
) -> tuple[woa.WOAState, Trace]:
    """Pure whole-run function (vmappable over `key`): `make_run(box_fitness, params)(key)`.

    Args:
        key: PRNG key (`seed_keys` uses `PRNGKey(seed)`).
        box_fitness: JAX function of f32[N, D] box positions (and a key first if
            `fitness_with_key`) returning fitness [N].
        params: `woa.WOAParams` (the box, N, T, variant, maximize).

    Returns:
        (final `WOAState`, per-iteration `Trace`).
    """
    return make_run(box_fitness, params, fitness_with_key=fitness_with_key)(key)


@dataclass(frozen=True)
class History:
    """Per-iteration history (leading axis: iteration t = 0 .. T-1)."""

    positions: np.ndarray  # [T, N, D] encoded (unit box)
    values: dict[str, np.ndarray]  # name -> [T, N] decoded
    fitness: np.ndarray  # [T, N] as returned by the fitness function
    leader_position: np.ndarray  # [T, D] encoded leader after iteration t
    leader_values: dict[str, np.ndarray]  # name -> [T] decoded leader
    leader_fitness: np.ndarray  # [T] leader fitness after t (NaN: no finite fitness yet)


@dataclass(frozen=True)
class Result:
    """Outcome of `optimize`: best point, history, evaluation count and bound flags."""

    best: dict[str, Any]  # name -> decoded value (int for Integer dims)
    best_fitness: float
    best_position: np.ndarray  # [D] encoded
    history: History
    n_evaluations: int
    n_iterations: int
    at_bound: dict[str, bool]  # name -> best value within 1 % of a bound (encoded box)
    warning: str | None
    backend: str
    state: woa.WOAState | None = field(repr=False)  # None for the other optimizers
    settings: dict = field(repr=False, default_factory=dict)
    optimizer: str = "woa"

    def summary(self) -> str:
        """A short printable report."""
        vals = ", ".join(f"{k}={_fmt(v)}" for k, v in self.best.items())
        lines = [
            f"{self.optimizer.upper()} best fitness {self.best_fitness:.6g} after "
            f"{self.n_iterations} iterations "
            f"({self.n_evaluations} evaluations, {self.backend} backend)",
            f"best: {vals}",
        ]
        if self.warning:
            lines.append(f"warning: {self.warning}")
        return "\n".join(lines)


def _fmt(v: Any) -> str:
    return str(v) if isinstance(v, int) else f"{v:.4g}"


def _settings(space, n_whales, n_iterations, seed, maximize, variant, fitness_with_key,
              optimizer="woa", encoding="unit") -> dict:
    other = {} if optimizer == "woa" else {"optimizer": optimizer}  # WOA run dirs unchanged
    if encoding != "unit":
        other["encoding"] = encoding
    return {
        **other,
        "format": 1,
        "space": space.describe(),
        "n_whales": n_whales,
        "n_iterations": n_iterations,
        "seed": seed,
        "maximize": bool(maximize),
        "variant": variant,
        "fitness_with_key": bool(fitness_with_key),
    }


def to_unit(x: Any, encoding: str) -> Any:
    """Positions in WOA's box -> the unit box (the identity for "unit"; (x + 1) / 2 centred)."""
    return x if encoding == "unit" else (x + 1.0) * 0.5


def _box_fitness(fitness_ref: Callable, space: SearchSpace, with_key: bool,
                 encoding: str = "unit") -> Callable:
    """The fitness of box positions; `fitness_ref()` gives the (weakly held) fitness_fn."""
    if with_key:
        return lambda k, x: fitness_ref()(k, space.decode(to_unit(x, encoding)))
    return lambda x: fitness_ref()(space.decode(to_unit(x, encoding)))


@dataclass
class _Compiled:
    """One cache entry: the params, the box fitness and its jitted programs (built lazily)."""

    fitness_ref: Callable[[], Callable | None]  # the fitness_fn, or None once it is gone
    params: woa.WOAParams
    box_fitness: Callable
    traces: bool | None = None  # backend "auto"'s verdict: does the fitness trace in JAX?
    run: Callable | None = None  # jit(make_run(...)): the whole run, one scan
    step: Callable | None = None  # jit(make_step(...)): one iteration (run_dir/on_iteration)


_CACHE: OrderedDict[Hashable, _Compiled] = OrderedDict()
_CACHE_STATS = {"hits": 0, "misses": 0}


def clear_cache() -> None:
    """Forget every compiled run (the next `optimize` call traces and compiles anew)."""
    _CACHE.clear()
    _CACHE_STATS.update(hits=0, misses=0)


def cache_info() -> dict[str, int]:
    """Entries in the compiled-run cache and its hits and misses since the last clear."""
    return {"entries": len(_CACHE), **_CACHE_STATS}


def _fitness_ref(fn: Callable) -> tuple[Hashable, Callable[[], Callable | None]]:
    """(identity, reference) of a fitness function: weak where Python allows it."""
    if inspect.ismethod(fn):  # `obj.f` is a new object at each access: key by obj and f
        return ("method", id(fn.__self__), id(fn.__func__)), weakref.WeakMethod(fn)
    try:
        return ("function", id(fn)), weakref.ref(fn)
    except TypeError:  # not weakly referenceable: held until its entry leaves the cache
        return ("function", id(fn)), lambda: fn


def _space_key(space: SearchSpace) -> tuple:
    """What the traced decode bakes in: each dimension's name, kind and bounds."""
    return tuple((n, d.kind, d.lo, d.hi) for n, d in space.dims.items())


def _compiled(fitness_fn: Callable, space: SearchSpace, n_whales, n_iterations, variant,
              maximize, fitness_with_key, encoding="unit") -> _Compiled:
    """The cache entry for these static settings, made (and params validated) on a miss."""
    ident, ref = _fitness_ref(fitness_fn)
    key = (ident, _space_key(space), type(n_whales), n_whales, type(n_iterations),
           n_iterations, variant, bool(maximize), bool(fitness_with_key), jnp.dtype(DTYPE).name)
    if encoding != "unit":
        key += (encoding,)
    try:
        entry = _CACHE.get(key)
    except TypeError:  # an unhashable setting: make_params below says what is wrong
        entry, key = None, None
    held = None if entry is None else entry.fitness_ref()
    if held is fitness_fn or (inspect.ismethod(fitness_fn) and held == fitness_fn):
        _CACHE.move_to_end(key)
        _CACHE_STATS["hits"] += 1
        return entry
    lower = np.zeros(space.n_dims) if encoding == "unit" else -np.ones(space.n_dims)
    params = woa.make_params(lower, np.ones(space.n_dims), n_whales=n_whales,
                             n_iterations=n_iterations, variant=variant, maximize=maximize,
                             dtype=DTYPE)
    entry = _Compiled(ref, params, _box_fitness(ref, space, fitness_with_key, encoding))
    _CACHE_STATS["misses"] += 1
    if key is not None:
        for k in [k for k, e in _CACHE.items() if e.fitness_ref() is None]:
            del _CACHE[k]  # its function was collected: nobody can pass it again
        _CACHE[key] = entry
        while len(_CACHE) > CACHE_SIZE:
            _CACHE.popitem(last=False)
    return entry


def _traces_in_jax(box_fitness, params, with_key) -> bool:
    x = jax.ShapeDtypeStruct((params.n_whales, params.n_dims), jnp.float32)
    try:
        if with_key:
            out = jax.eval_shape(box_fitness, jax.random.PRNGKey(0), x)
        else:
            out = jax.eval_shape(box_fitness, x)
    except Exception:  # noqa: BLE001 - anything that cannot trace runs on the host
        return False
    shape = getattr(out, "shape", None)
    if shape is None or int(np.prod(shape)) != params.n_whales:
        raise ValueError(
            f"fitness_fn must return one fitness per whale, shape [{params.n_whales}], got "
            f"{shape}"
        )
    return True


def _bound_warning(space: SearchSpace, best_pos: np.ndarray, best: dict, flags: dict):
    hit = [n for n, f in flags.items() if f]
    if not hit:
        return None
    parts = []
    for n in hit:
        d = space.dims[n]
        side = "lower" if best_pos[space.names.index(n)] <= 0.5 else "upper"
        parts.append(f"{n}={_fmt(best[n])} ({side} bound {d.lo if side == 'lower' else d.hi})")
    return (
        "the best point lies within 1% of a search bound for " + ", ".join(parts)
        + "; the optimum may lie outside the search range, consider widening it"
    )


class _Recorder:
    """Accumulates per-iteration rows (NumPy) and serialises them for checkpoints."""

    KEYS = ("positions", "fitness", "leader_position", "leader_score")

    def __init__(self, saved: dict | None = None):
        self.rows: dict[str, list[np.ndarray]] = {k: [] for k in self.KEYS}
        if saved:
            for k in self.KEYS:
                self.rows[k] = list(np.asarray(saved[k]))

    def add(self, row: Trace) -> None:
        for k in self.KEYS:
            self.rows[k].append(np.asarray(getattr(row, k)))

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.stack(v) for k, v in self.rows.items()}


def optimize(
    fitness_fn: Callable,
    space: SearchSpace,
    *,
    n_whales: int = 8,
    n_iterations: int = 10,
    seed: int = 0,
    maximize: bool = True,
    variant: str = "reference",
    backend: str = "auto",
    fitness_with_key: bool = False,
    run_dir: str | Path | None = None,
    on_iteration: Callable | None = None,
    optimizer: str | type = "woa",
    encoding: str = "unit",
) -> Result:
    """Run the Whale Optimization Algorithm (or a baseline) over `space`; the best point.

    The algorithm is `woa_jax.woa` (variant "reference" by default: the authors' code, one
    scalar A, C, l, p per whale; paper Eq. 1-8; "per_dimension" reads A, C per dimension).
    It runs `n_iterations` iterations of `n_whales` evaluations each, so exactly
    `n_iterations * n_whales` fitness evaluations; iteration 0 evaluates the initial random
    population, iterations 1 .. T-1 the moved ones (the reference code's loop).

    Args:
        fitness_fn: `fitness_fn(values)` (or `fitness_fn(key, values)` with
            `fitness_with_key`) where `values` maps each dimension name to an array [N] of
            decoded values (Integer dims as int32); returns fitness [N]. On the jax path the
            arrays are JAX (traced), on the host path NumPy. The jax path's compiled run is
            cached per function object and static settings: pass the same function again
            (not a new lambda) and a later call neither traces nor compiles (see
            `clear_cache`; the persistent compile cache is set up by the caller, see the
            module docstring).
        space: the `SearchSpace` (encoded to the unit box for the optimiser).
        n_whales, n_iterations, seed: population size N, iterations T, PRNG seed.
        maximize: maximise (True) or minimise the fitness; NaN/inf count as worst.
        variant: "reference" or "per_dimension".
        backend: "jax" (whole run one jitted `lax.scan`; per-iteration jitted steps when
            `run_dir` or `on_iteration` is given), "host" (Python ask/tell loop, for
            fitness that runs outside JAX, e.g. a simulator), or "auto": "jax" when `fitness_fn`
            traces under `jax.eval_shape`, else "host". Pass "host" explicitly for fitness
            functions with side effects (auto calls them once with abstract values).
        fitness_with_key: pass a fresh key per iteration, `fold_in`-derived from seed and t
            (the same on both paths and on resume).
        run_dir: checkpoint the state atomically after every iteration and resume from it
            (refused, naming the setting, if the saved settings differ; `backend` may
            differ). A finished run returns without evaluating.
        on_iteration: `on_iteration(t, values, fitness, state)`, called after iteration t's
            evaluation and tell, before its checkpoint is written (so after a kill it may be
            called again for the same t on resume: write idempotently).
        optimizer: "woa" (default) or a baseline with the same budget (N points per
            iteration, T iterations): a name in `woa_jax.optimizers.OPTIMIZERS` ("random",
            "pso" (evosax), "tpe" (Optuna), "cma_es" (evosax)) or a class that follows
            `woa_jax.optimizers.BoxOptimizer`; see `woa_jax.optimizers`. The baselines run
            on the host path (`backend` "auto" or "host"), resume by replaying their saved
            iterations, and their leader is kept by the same rule as WOA's
            (`woa.update_leader`: the best score so far, strict improvement).
        encoding: where WOA's box lies. "unit" (default): [0, 1]^D, so the origin that
            WOA's moves pull towards (|C X* - X|, Eq. 1-2, 7-8) is the lower corner of
            `space`; "centred": [-1, 1]^D, the origin at the centre of `space` (the same
            equations, as the reference code runs on a box symmetric about 0). WOA only;
            History and `best_position` are in the unit box for both, `state` in WOA's box.

    Returns:
        `Result` with the best decoded values, best fitness, history, evaluation count and
        per-dimension `at_bound` flags (a `BoundWarning` is issued when any is set).

    Raises:
        ValueError: bad arguments, wrong fitness shape, or a run_dir with other settings.
    """
    if not isinstance(space, SearchSpace):
        raise ValueError(f"space must be a SearchSpace, got {type(space).__name__}")
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    opt_cls = optimizers.lookup(optimizer)
    name = opt_cls.name
    is_woa = opt_cls is optimizers.WOA  # WOA runs as JAX code; any other on the host loop
    if not is_woa and backend == "jax":
        raise ValueError(f"optimizer {name!r} runs on the host: backend must be 'host' "
                         "or 'auto', got 'jax'")
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool):
        raise ValueError(f"seed must be an integer, got {seed!r}")
    if encoding not in ENCODINGS:
        raise ValueError(f"encoding must be one of {list(ENCODINGS)}, got {encoding!r}")
    if not is_woa and encoding != "unit":
        raise ValueError(f"encoding {encoding!r} is a WOA option: optimizer {name!r} needs "
                         "encoding 'unit'")
    entry = _compiled(fitness_fn, space, n_whales, n_iterations, variant, maximize,
                      fitness_with_key, encoding)
    params = entry.params
    settings = _settings(space, n_whales, n_iterations, int(seed), maximize, variant,
                         fitness_with_key, name, encoding)
    if not is_woa:
        return _optimize_other(opt_cls, fitness_fn, space, params, settings, int(seed),
                               fitness_with_key, run_dir, on_iteration)
    if backend == "auto":
        if entry.traces is None:
            entry.traces = _traces_in_jax(entry.box_fitness, params, fitness_with_key)
        backend = "jax" if entry.traces else "host"

    if backend == "jax" and run_dir is None and on_iteration is None:
        if entry.run is None:
            entry.run = jax.jit(make_run(entry.box_fitness, params,
                                         fitness_with_key=fitness_with_key))
        state, trace = entry.run(jax.random.PRNGKey(int(seed)))
        hist = {k: np.asarray(getattr(trace, k)) for k in _Recorder.KEYS}
        return _result(space, params, state, hist, backend, settings, encoding=encoding)

    init_key, loop_key = seed_keys(int(seed))
    state = woa.init(init_key, params)
    saved = None
    if run_dir is not None:
        checkpoint.check_or_write_settings(Path(run_dir), settings)
        saved = checkpoint.load(Path(run_dir))
        if saved is not None:
            state = serialization.from_state_dict(state, saved["state"])
            state = jax.tree.map(jnp.asarray, state)
    if backend == "jax" and entry.step is None:
        entry.step = jax.jit(make_step(entry.box_fitness, params,
                                       fitness_with_key=fitness_with_key))
    hist = _loop(fitness_fn, entry.step, space, params, state, loop_key, backend,
                 fitness_with_key, run_dir, on_iteration, saved, encoding)
    state = hist.pop("state")
    return _result(space, params, state, hist, backend, settings, encoding=encoding)


_ask, _tell = jax.jit(woa.ask), jax.jit(woa.tell)  # params are arguments: one jit for all


def _loop(fitness_fn, step, space, params, state, loop_key, backend, with_key,
          run_dir, on_iteration, saved, encoding="unit") -> dict:
    """Iterate from state.iteration to T (host fitness, or the jitted jax `step`)."""
    rec = _Recorder(saved["history"] if saved else None)
    for t in range(int(state.iteration), params.n_iterations):
        if backend == "jax":
            state, row = step(state, loop_key, t)
            values = _decode_numpy(space, to_unit(np.asarray(row.positions), encoding))
        else:
            ask_key, tell_key, fit_key = iteration_keys(loop_key, t)
            x, state = _ask(ask_key, state, params)
            values = _decode_numpy(space, to_unit(np.asarray(x), encoding))
            f = fitness_fn(fit_key, values) if with_key else fitness_fn(values)
            f = _check_fitness(f, params.n_whales)
            state = _tell(tell_key, x, f, state, params)
            row = Trace(x, f, state.leader_position, state.leader_score)
        rec.add(row)
        if on_iteration is not None:
            on_iteration(t, values, np.asarray(row.fitness), state)
        if run_dir is not None:
            checkpoint.save(Path(run_dir), serialization.to_state_dict(state), rec.arrays())
    out = rec.arrays()
    out["state"] = state
    return out


_update_leader = jax.jit(woa.update_leader)


def _optimize_other(opt_cls, fitness_fn, space, params, settings, seed, with_key, run_dir,
                    on_iteration) -> Result:
    """A baseline's host loop; on resume its saved iterations are replayed, not evaluated.

    The leader (best so far) is `woa.update_leader` over each iteration's scores, the rule
    of WOA's `tell`, starting from WOA's "no leader yet" (the box centre, score +inf).
    """
    name, n, t_max = opt_cls.name, params.n_whales, params.n_iterations
    opt = optimizers.make_optimizer(opt_cls, n_dims=space.n_dims, n_whales=n,
                                    n_iterations=t_max, seed=seed, maximize=params.maximize)
    saved = None
    if run_dir is not None:
        checkpoint.check_or_write_settings(Path(run_dir), settings)
        saved = checkpoint.load(Path(run_dir))
    done = saved["history"]["fitness"].shape[0] if saved else 0
    loop_key = seed_keys(seed)[1]
    rec = _Recorder()
    leader = (jnp.full(space.n_dims, 0.5, jnp.float32), jnp.asarray(jnp.inf, jnp.float32))
    for t in range(t_max):
        x = np.asarray(opt.ask(t), np.float32)
        if t < done:
            f = np.asarray(saved["history"]["fitness"][t])
            if not np.array_equal(x, np.asarray(saved["history"]["positions"][t])):
                raise RuntimeError(f"resume of {name} in {run_dir}: iteration {t} asked other "
                                   "points than saved (is the optimizer's library version "
                                   "the same?)")
        else:
            values = _decode_numpy(space, x)
            fit_key = iteration_keys(loop_key, t)[2]
            f = fitness_fn(fit_key, values) if with_key else fitness_fn(values)
            f = np.asarray(_check_fitness(f, n))
        opt.tell(t, x, f)
        leader = _update_leader(*leader, x, score(f, params.maximize))
        rec.add(Trace(x, f, *leader))
        if t >= done:
            if on_iteration is not None:
                on_iteration(t, values, f, None)
            if run_dir is not None:
                checkpoint.save(Path(run_dir), {"optimizer": name, "iteration": t + 1},
                                rec.arrays())
    return _result(space, params, None, rec.arrays(), "host", settings, name)


def _decode_numpy(space: SearchSpace, unit: Any) -> dict[str, np.ndarray]:
    """Box positions [..., D] -> fresh NumPy values in name order (float32; Integer int32).

    `space.decode` on NumPy, so nothing is jitted; its values equal the traced decode's to
    float32 rounding (XLA may fuse the multiply-add; a log-uniform value's exponent
    carries it into a relative 1e-6), integers exactly.
    """
    values = space.decode(np.asarray(unit, np.float32))
    return {n: np.asarray(values[n], np.int32 if isinstance(d, Integer) else np.float32)
            for n, d in space.dims.items()}


def _check_fitness(f: Any, n: int) -> jax.Array:
    arr = np.asarray(f, dtype=np.float32)
    if arr.size != n:
        raise ValueError(f"fitness_fn must return one fitness per whale, shape [{n}], got "
                         f"{arr.shape}")
    return jnp.asarray(arr.reshape(n))


def _result(space, params, state, hist, backend, settings, optimizer="woa",
            encoding="unit") -> Result:
    if encoding != "unit":  # History and best_position in the unit box
        hist = {**hist, "positions": to_unit(hist["positions"], encoding),
                "leader_position": to_unit(hist["leader_position"], encoding)}
    if state is not None:
        best_pos = to_unit(np.asarray(state.leader_position), encoding)
        best_score, n_evals = state.leader_score, int(state.n_evaluations)
    else:
        best_pos, best_score = hist["leader_position"][-1], hist["leader_score"][-1]
        n_evals = int(hist["fitness"].size)
    best = {k: v.item() for k, v in _decode_numpy(space, best_pos).items()}
    best_fitness = float(woa.from_score(jnp.asarray(best_score), params.maximize))
    leader_fit = np.asarray(woa.from_score(jnp.asarray(hist["leader_score"]), params.maximize))
    history = History(
        positions=hist["positions"],
        values=_decode_numpy(space, hist["positions"]),
        fitness=hist["fitness"],
        leader_position=hist["leader_position"],
        leader_values=_decode_numpy(space, hist["leader_position"]),
        leader_fitness=leader_fit,
    )
    flags = space.at_bound(best_pos, BOUND_TOL)
    msg = _bound_warning(space, best_pos, best, flags)
    if not np.isfinite(best_fitness):
        msg = "no whale returned a finite fitness; the best values are the box centre"
        warnings.warn(msg, RuntimeWarning, stacklevel=3)
    elif msg:
        warnings.warn(msg, BoundWarning, stacklevel=3)
    return Result(
        best=best,
        best_fitness=best_fitness,
        best_position=best_pos,
        history=history,
        n_evaluations=n_evals,
        n_iterations=params.n_iterations,
        at_bound=flags,
        warning=msg,
        backend=backend,
        state=state,
        settings=settings,
        optimizer=optimizer,
    )
