"""WOA and its baselines behind one host ask/tell interface over the unit box.

Every optimiser asks N points of the encoded box [0, 1]^D per iteration for T iterations,
so each makes exactly N * T fitness evaluations: budgets are equal by construction.

- ``woa``: `woa_jax.woa` with `optimize`'s keys (the same run as `optimize(...)`).
- ``random``: uniform points in the box, N per iteration.
- ``pso``: evosax's `PSO` (Kennedy & Eberhart; evosax's default coefficients), asked
  points clipped to the box before they are evaluated and told.
- ``cma_es``: evosax's `CMA_ES` (Hansen's defaults for the population size N), started at
  the box centre with step size 0.25 (a quarter of the box's width); asked points clipped to
  the box before they are evaluated, and the clipped points told (repair). Iteration 0
  is told the shared initial population (like PSO's). NaN and inf are told as NaN.
- ``tpe``: Optuna's `TPESampler` through `study.ask` / `study.tell`, N trials asked per
  iteration (``constant_liar`` so that a batch spreads out).

Paired seeds: for a given seed every optimiser's iteration 0 is WOA's initial population
(uniform in the box; TPE gets it as enqueued trials), so runs of different optimisers with
the same seed share iteration 0 and the fitness keys of `optimize`, and differ only by how
they search. NaN and inf fitness count as the worst value for every optimiser.

Choosing one: `optimize(..., optimizer=...)` and `make_optimizer` take a name from
`OPTIMIZERS` (the registry `REGISTRY`, looked up in one place, `lookup`) or a class that
follows `BoxOptimizer` (a `name`, the constructor `(n_dims, n_whales, n_iterations, seed,
maximize)`, `ask` and `tell`). `optimize` runs `WOA` as JAX code (whole-run scan,
checkpointed state); every other optimiser in a host ask/tell loop that resumes by
replaying its saved iterations, its leader kept by `woa.update_leader` like WOA's.

evosax and Optuna are optional (``pip install ".[hpo]"``), imported only when chosen.
"""

from __future__ import annotations

import functools
from typing import Any, Protocol

import jax
import jax.numpy as jnp
import numpy as np

from woa_jax import woa

HPO_INSTALL = 'pip install ".[hpo]"'


class BoxOptimizer(Protocol):
    """N points of the unit box per iteration; told their fitness in the caller's sign.

    Made as `cls(n_dims, n_whales, n_iterations, seed, maximize)`; `name` is what run
    directories record (a resume must name the same).
    """

    name: str

    def ask(self, t: int) -> np.ndarray:
        """Points f32[N, D] in [0, 1] to evaluate at iteration t (t = 0, 1, ... in order)."""
        ...

    def tell(self, t: int, x: np.ndarray, fitness: np.ndarray) -> None:
        """Fitness [N] of the points `ask(t)` returned."""
        ...


def seed_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """(init_key, loop_key) of a run with this seed."""
    k = jax.random.split(jax.random.PRNGKey(seed))
    return k[0], k[1]


def iteration_keys(loop_key: jax.Array, t) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(ask_key, tell_key, fitness_key) of iteration t, derived from the loop key only."""
    k = jax.random.split(jax.random.fold_in(loop_key, t), 3)
    return k[0], k[1], k[2]


def initial_population(seed: int, n: int, d: int) -> np.ndarray:
    """WOA's initial population for this seed (f32[n, d], uniform in the box)."""
    params = woa.make_params(np.zeros(d), np.ones(d), n_whales=n, n_iterations=1)
    return np.asarray(woa.init(seed_keys(seed)[0], params).positions)


def score(fitness: np.ndarray, maximize: bool) -> np.ndarray:
    """`woa.to_score` as NumPy f32: -fitness when maximising, +inf for NaN or inf fitness."""
    return np.asarray(woa.to_score(np.asarray(fitness, np.float32), maximize))


class WOA:
    """`woa_jax.woa` (reference variant by default) with `optimize`'s keys."""

    name = "woa"

    def __init__(self, n_dims: int, n_whales: int, n_iterations: int, seed: int,
                 maximize: bool = True, variant: str = "reference"):
        self.params = woa.make_params(np.zeros(n_dims), np.ones(n_dims), n_whales=n_whales,
                                      n_iterations=n_iterations, variant=variant,
                                      maximize=maximize)
        init_key, self.loop_key = seed_keys(seed)
        self.state = woa.init(init_key, self.params)
        self._ask, self._tell = jax.jit(woa.ask), jax.jit(woa.tell)

    def ask(self, t: int) -> np.ndarray:
        ask_key, _, _ = iteration_keys(self.loop_key, t)
        x, self.state = self._ask(ask_key, self.state, self.params)
        return np.asarray(x)

    def tell(self, t: int, x: np.ndarray, fitness: np.ndarray) -> None:
        _, tell_key, _ = iteration_keys(self.loop_key, t)
        f = jnp.asarray(np.asarray(fitness, np.float32))
        self.state = self._tell(tell_key, jnp.asarray(x), f, self.state, self.params)


class RandomSearch:
    """Uniform points in the box, N per iteration (iteration 0: WOA's initial population)."""

    name = "random"

    def __init__(self, n_dims: int, n_whales: int, n_iterations: int, seed: int,
                 maximize: bool = True):
        self.n, self.d, self.seed = n_whales, n_dims, seed
        self.loop_key = seed_keys(seed)[1]

    def ask(self, t: int) -> np.ndarray:
        if t == 0:
            return initial_population(self.seed, self.n, self.d)
        ask_key, _, _ = iteration_keys(self.loop_key, t)
        return np.asarray(jax.random.uniform(ask_key, (self.n, self.d), jnp.float32))

    def tell(self, t: int, x: np.ndarray, fitness: np.ndarray) -> None:
        del t, x, fitness  # memoryless


class _EvosaxSearch:
    """An evosax strategy on the box (minimising the score); asked points clipped to [0, 1],
    iteration 0 asks WOA's initial population. Subclasses name the algorithm and tell."""

    algorithm = ""

    def __init__(self, n_dims: int, n_whales: int, n_iterations: int, seed: int,
                 maximize: bool = True):
        self.es = _evosax(self.algorithm, n_whales, n_dims)
        self.params = self.es.default_params
        self.n, self.d, self.seed, self.maximize = n_whales, n_dims, seed, maximize
        self.loop_key = seed_keys(seed)[1]
        self.state = None

    def ask(self, t: int) -> np.ndarray:
        if t == 0:
            return initial_population(self.seed, self.n, self.d)
        ask_key, _, _ = iteration_keys(self.loop_key, t)
        x, self.state = self.es.ask(ask_key, self.state, self.params)
        return np.clip(np.asarray(x, np.float32), 0.0, 1.0)


class PSO(_EvosaxSearch):
    """evosax's PSO, its swarm initialised from the evaluated initial population."""

    name = "pso"
    algorithm = "PSO"

    def tell(self, t: int, x: np.ndarray, fitness: np.ndarray) -> None:
        ask_key, tell_key, _ = iteration_keys(self.loop_key, t)
        s = jnp.asarray(score(fitness, self.maximize))
        xj = jnp.asarray(x, jnp.float32)
        if t == 0:
            self.state = self.es.init(ask_key, xj, s, self.params)
        else:
            self.state, _ = self.es.tell(tell_key, xj, s, self.state, self.params)


class CMAES(_EvosaxSearch):
    """evosax's CMA-ES: mean 0.5, step 0.25; the initial population is its first tell."""

    name = "cma_es"
    algorithm = "CMA_ES"
    STD_INIT = 0.25

    def __init__(self, n_dims: int, n_whales: int, n_iterations: int, seed: int,
                 maximize: bool = True):
        if n_whales < 2:
            raise ValueError(f"optimizer 'cma_es' needs n_whales >= 2, got {n_whales}")
        super().__init__(n_dims, n_whales, n_iterations, seed, maximize)
        self.params = self.params.replace(std_init=jnp.float32(self.STD_INIT))

    def tell(self, t: int, x: np.ndarray, fitness: np.ndarray) -> None:
        ask_key, tell_key, _ = iteration_keys(self.loop_key, t)
        s = score(fitness, self.maximize)
        s = jnp.asarray(np.where(np.isinf(s), np.nan, s))  # evosax ranks NaN last
        if t == 0:
            self.state = self.es.init(ask_key, jnp.full(self.d, 0.5, jnp.float32), self.params)
        self.state, _ = self.es.tell(tell_key, jnp.asarray(x, jnp.float32), s, self.state,
                                     self.params)


class TPE:
    """Optuna's TPE over the box: N trials asked per iteration, the first N enqueued."""

    name = "tpe"

    def __init__(self, n_dims: int, n_whales: int, n_iterations: int, seed: int,
                 maximize: bool = True):
        optuna = _import("optuna")
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.optuna = optuna
        # startup = iteration 0 (the shared initial population); TPE from iteration 1 on
        sampler = optuna.samplers.TPESampler(seed=seed, n_startup_trials=n_whales,
                                             constant_liar=True)
        self.study = optuna.create_study(sampler=sampler,
                                         direction="maximize" if maximize else "minimize")
        self.dists = {f"x{j}": optuna.distributions.FloatDistribution(0.0, 1.0)
                      for j in range(n_dims)}
        for row in initial_population(seed, n_whales, n_dims):
            self.study.enqueue_trial({f"x{j}": float(v) for j, v in enumerate(row)})
        self.n, self.maximize = n_whales, maximize
        self._trials: list = []

    def ask(self, t: int) -> np.ndarray:
        self._trials = [self.study.ask(self.dists) for _ in range(self.n)]
        return np.asarray([[tr.params[k] for k in self.dists] for tr in self._trials],
                          np.float32)

    def tell(self, t: int, x: np.ndarray, fitness: np.ndarray) -> None:
        failed = self.optuna.trial.TrialState.FAIL
        for tr, f, s in zip(self._trials, fitness, score(fitness, self.maximize), strict=True):
            if np.isinf(s):  # NaN or inf fitness
                self.study.tell(tr, state=failed)
            else:
                self.study.tell(tr, float(f))


@functools.lru_cache(maxsize=32)
def _evosax(algorithm: str, n_whales: int, n_dims: int):
    """One evosax algorithm object per (algorithm, N, D): its jitted ask/tell (static in
    the object) compile once per process, not once per run. The objects hold no run state."""
    cls = _import("evosax.algorithms", algorithm)
    return cls(population_size=n_whales, solution=jnp.zeros(n_dims))


def _import(module: str, attr: str | None = None):
    import importlib

    try:
        mod = importlib.import_module(module)
    except ImportError as err:
        raise ImportError(f"this optimizer needs {module.split('.')[0]} ({err}); install it "
                          f"with {HPO_INSTALL}") from err
    return getattr(mod, attr) if attr else mod


REGISTRY: dict[str, type] = {c.name: c for c in (WOA, RandomSearch, PSO, TPE, CMAES)}
OPTIMIZERS = tuple(REGISTRY)  # ("woa", "random", "pso", "tpe", "cma_es")


def lookup(optimizer: str | type) -> type:
    """The optimiser class of `optimizer`: a name in `OPTIMIZERS`, or a `BoxOptimizer` class.

    Raises:
        ValueError: an unknown name, a class without `name`, `ask` and `tell`, or one whose
            name is a registered optimiser's (the message names the parameter `optimizer`
            and lists the allowed names).
    """
    if isinstance(optimizer, str):
        if optimizer in REGISTRY:
            return REGISTRY[optimizer]
    elif (isinstance(optimizer, type) and isinstance(getattr(optimizer, "name", None), str)
          and callable(getattr(optimizer, "ask", None))
          and callable(getattr(optimizer, "tell", None))
          and REGISTRY.get(optimizer.name, optimizer) is optimizer):  # no borrowed names
        return optimizer
    raise ValueError(f"optimizer must be one of {list(OPTIMIZERS)} or a BoxOptimizer class "
                     f"(with name, ask and tell), got {optimizer!r}")


def make_optimizer(name: str | type, *, n_dims: int, n_whales: int, n_iterations: int,
                   seed: int, maximize: bool = True, variant: str = "reference"
                   ) -> BoxOptimizer:
    """The optimiser `name` (one of OPTIMIZERS, or a BoxOptimizer class) over [0, 1]^n_dims.

    `variant` is WOA's (see `woa_jax.woa`); the other optimisers have none.

    Raises:
        ValueError: an unknown name (the message lists the allowed ones).
        ImportError: evosax or Optuna missing for pso, cma_es or tpe (the message says how
            to install).
    """
    cls: Any = lookup(name)
    if cls is WOA:
        return WOA(n_dims, n_whales, n_iterations, seed, maximize, variant)
    return cls(n_dims, n_whales, n_iterations, seed, maximize)
