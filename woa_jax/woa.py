"""The Whale Optimization Algorithm (Mirjalili & Lewis, 2016) as pure functions (evosax shape).

    state = init(key, params)
    x, state = ask(key, state, params)          # x: [N, D] positions to evaluate
    state = tell(key, x, fitness, state, params)

Semantics (variant "reference", the default) follow the authors' reference code (WOA.m):
one iteration t = 0 .. T-1 evaluates the current population, updates the leader (the best
position ever seen, paper's X*), then moves every whale with

- a = 2 - 2 t / T (falls linearly from 2 towards 0; paper Eq. 3), a2 = -1 - t / T;
- per whale one scalar r1, r2, p and l: A = 2 a r1 - a (Eq. 3), C = 2 r2 (Eq. 4),
  l = (a2 - 1) * rand + 1 in (a2, 1], b = 1;
- p < 0.5 and |A| < 1: encircle the leader, D = |C X* - X|, X' = X* - A D (Eq. 1-2);
- p < 0.5 and |A| >= 1: explore around a random whale of the population,
  D = |C X_rand - X|, X' = X_rand - A D (Eq. 7-8); as in the reference code's inner loop the
  random whale is drawn anew for every dimension;
- p >= 0.5: spiral, X' = |X* - X| e^(b l) cos(2 pi l) + X* (Eq. 5; the 50 % choice is Eq. 6);
- then clip to the bounds [lower, upper] (the reference clips at the start of the next
  iteration, before evaluating: the same thing).

The moves of the reference code are done in place whale after whale, so a random whale
drawn later in the sweep may already have moved; here all whales move from the same
population snapshot (one function vmapped over split keys). That is the only deviation.

Variant "per_dimension" reads the paper's vector equations literally: r1, r2 (hence A, C)
are drawn per dimension, the encircle/explore choice is made per dimension on |A_j|, and
the random whale is one per whale; p and l stay scalar per whale.

Fitness is maximised or minimised (`WOAParams.maximize`); internally a score is minimised.
NaN and +-inf fitness count as the worst possible score and never become the leader.

`ask` at iteration t > 0 does the move that followed evaluation t - 1, so a run of T
iterations makes exactly T * N fitness evaluations (the initial population's evaluation is
iteration 0), as in the reference code's loop; the reference's final move is never
evaluated and is not made here.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

VARIANTS = ("reference", "per_dimension")

ENCIRCLE, EXPLORE, SPIRAL = 0, 1, 2


@struct.dataclass
class WOAParams:
    """Settings of a WOA run; array fields are data, the rest fixes shapes and branches."""

    lower: jax.Array  # f32[D]
    upper: jax.Array  # f32[D]
    b: float | jax.Array = 1.0  # spiral shape constant (Eq. 5)
    n_whales: int = struct.field(pytree_node=False, default=8)
    n_iterations: int = struct.field(pytree_node=False, default=10)
    variant: str = struct.field(pytree_node=False, default="reference")
    maximize: bool = struct.field(pytree_node=False, default=False)

    @property
    def n_dims(self) -> int:
        """Number of dimensions D."""
        return self.lower.shape[-1]


@struct.dataclass
class WOAState:
    """Population, leader and counters of a WOA run."""

    positions: jax.Array  # f32[N, D]: last evaluated population (initial one before iter 0)
    scores: jax.Array  # f32[N]: their scores (minimised; +inf = worst / not evaluated)
    leader_position: jax.Array  # f32[D]: best position ever evaluated (X*)
    leader_score: jax.Array  # f32[]: its score; +inf until a finite fitness was seen
    branch: jax.Array  # i32[N, D]: branch of the last move (ENCIRCLE/EXPLORE/SPIRAL)
    iteration: jax.Array  # i32[]: number of completed tells
    n_evaluations: jax.Array  # i32[]: fitness evaluations so far


def make_params(
    lower,
    upper,
    *,
    n_whales: int = 8,
    n_iterations: int = 10,
    variant: str = "reference",
    maximize: bool = False,
    b: float = 1.0,
    dtype=jnp.float32,
) -> WOAParams:
    """Build and validate `WOAParams` for the box [lower, upper]^D.

    `dtype` (float32 by default) is the dtype of positions and scores; float64 needs
    `jax_enable_x64` (the benchmark uses it to match the reference code's doubles).

    Raises:
        ValueError: unknown variant, n_whales < 1, n_iterations < 1, a bad box or float64
            without x64.
    """
    if jnp.dtype(dtype) == jnp.float64 and not jax.config.jax_enable_x64:
        raise ValueError("dtype float64 needs jax.config.update('jax_enable_x64', True)")
    if variant not in VARIANTS:
        raise ValueError(f"variant must be one of {list(VARIANTS)}, got {variant!r}")
    if not isinstance(n_whales, int) or n_whales < 1:
        raise ValueError(f"n_whales must be an integer >= 1, got {n_whales!r}")
    if not isinstance(n_iterations, int) or n_iterations < 1:
        raise ValueError(f"n_iterations must be an integer >= 1, got {n_iterations!r}")
    lower = jnp.asarray(lower, dtype).reshape(-1)
    upper = jnp.asarray(upper, dtype).reshape(-1)
    if lower.shape != upper.shape or not bool(jnp.all(lower < upper)):
        raise ValueError("lower and upper must have the same shape and lower < upper everywhere")
    return WOAParams(
        lower=lower,
        upper=upper,
        b=b,
        n_whales=n_whales,
        n_iterations=n_iterations,
        variant=variant,
        maximize=bool(maximize),
    )


def a_schedule(t, n_iterations: int):
    """Eq. 3's a after evaluation t: 2 - 2 t / T (2 at t = 0, 2 / T at the last move)."""
    return 2.0 - 2.0 * t / n_iterations


def a2_schedule(t, n_iterations: int):
    """Reference code's a2 after evaluation t: -1 - t / T; l is drawn in (a2, 1]."""
    return -1.0 - t / n_iterations


def to_score(fitness: jax.Array, maximize: bool, dtype=jnp.float32) -> jax.Array:
    """Fitness -> score to minimise (in `dtype`); NaN and +-inf become +inf (the worst)."""
    fitness = jnp.asarray(fitness, dtype)
    score = -fitness if maximize else fitness
    return jnp.where(jnp.isfinite(score), score, jnp.inf)


def from_score(score: jax.Array, maximize: bool) -> jax.Array:
    """Score -> fitness in the caller's sign (+inf score -> NaN: no valid fitness)."""
    fit = -score if maximize else score
    return jnp.where(jnp.isfinite(score), fit, jnp.nan)


def init(key: jax.Array, params: WOAParams, initial: jax.Array | None = None) -> WOAState:
    """Draw the initial population uniformly in the box (or take `initial`, clipped).

    Args:
        key: PRNG key.
        params: `WOAParams`.
        initial: optional f32[N, D] starting positions.

    Returns:
        A `WOAState` at iteration 0 with no leader yet.
    """
    n, d = params.n_whales, params.n_dims
    dtype = params.lower.dtype
    if initial is None:
        u = jax.random.uniform(key, (n, d), dtype)
        positions = params.lower + u * (params.upper - params.lower)
    else:
        positions = jnp.clip(jnp.asarray(initial, dtype), params.lower, params.upper)
        if positions.shape != (n, d):
            raise ValueError(f"initial must have shape {(n, d)}, got {positions.shape}")
    return WOAState(
        positions=positions,
        scores=jnp.full((n,), jnp.inf, dtype),
        leader_position=(params.lower + params.upper) / 2.0,
        leader_score=jnp.asarray(jnp.inf, dtype),
        branch=jnp.full((n, d), -1, jnp.int32),
        iteration=jnp.asarray(0, jnp.int32),
        n_evaluations=jnp.asarray(0, jnp.int32),
    )


def draw_coefficients(
    key, a, a2, n_dims: int, n_whales: int, per_dimension: bool, dtype=jnp.float32
):
    """Draw one whale's A, C (Eq. 3-4), l, p (Eq. 6) and random-whale indices.

    All from a single `uniform` draw (one threefry call per whale). Reference variant:
    scalar A, C, l, p and one random whale index per dimension (i32[D]); per_dimension:
    A, C of shape [D], scalar l, p and one random whale index (broadcast to i32[D]).

    Returns:
        (A, C, l, p, rand_index)
    """
    k = n_dims if per_dimension else 1
    n_idx = 1 if per_dimension else n_dims
    u = jax.random.uniform(key, (2 * k + 2 + n_idx,), dtype)
    r1, r2 = u[:k], u[k : 2 * k]
    if not per_dimension:
        r1, r2 = r1[0], r2[0]
    big_a = 2.0 * a * r1 - a
    big_c = 2.0 * r2
    l = (a2 - 1.0) * u[2 * k] + 1.0
    p = u[2 * k + 1]
    # floor(N * rand) as in the reference (its + 1 is MATLAB's 1-based indexing)
    idx = jnp.minimum(jnp.floor(u[2 * k + 2 :] * n_whales), n_whales - 1).astype(jnp.int32)
    return big_a, big_c, l, p, jnp.broadcast_to(idx, (n_dims,))


def move_whale(
    key: jax.Array,
    x: jax.Array,
    population: jax.Array,
    leader: jax.Array,
    a: jax.Array,
    a2: jax.Array,
    params: WOAParams,
) -> tuple[jax.Array, jax.Array]:
    """Move one whale (Eq. 1-2 encircle, 5-6 spiral, 7-8 explore), unclipped.

    Args:
        key: PRNG key for this whale and iteration.
        x: f32[D] its position; population: f32[N, D]; leader: f32[D] (X*).
        a, a2: the schedules for this iteration; params: `WOAParams`.

    Returns:
        (new position f32[D], branch i32[D]).
    """
    n, d = population.shape
    per_dim = params.variant == "per_dimension"
    big_a, big_c, l, p, idx = draw_coefficients(key, a, a2, d, n, per_dim, population.dtype)
    x_rand = population[idx, jnp.arange(d)]  # x_rand[j] = population[idx[j], j]
    explore = x_rand - big_a * jnp.abs(big_c * x_rand - x)
    encircle = leader - big_a * jnp.abs(big_c * leader - x)
    spiral = jnp.abs(leader - x) * jnp.exp(params.b * l) * jnp.cos(2.0 * jnp.pi * l) + leader
    is_explore = jnp.broadcast_to(jnp.abs(big_a) >= 1.0, (d,))
    shrink = jnp.where(is_explore, explore, encircle)
    new = jnp.where(p < 0.5, shrink, spiral)
    branch = jnp.where(p < 0.5, jnp.where(is_explore, EXPLORE, ENCIRCLE), SPIRAL)
    return new, branch.astype(jnp.int32)


def ask(key: jax.Array, state: WOAState, params: WOAParams) -> tuple[jax.Array, WOAState]:
    """Positions to evaluate at iteration t = state.iteration.

    At t = 0 the initial population; at t > 0 every whale moved (vmapped `move_whale`,
    one split key each) with a = a_schedule(t - 1), a2 = a2_schedule(t - 1), then clipped.

    Args:
        key: PRNG key; params: `WOAParams`; state: `WOAState`.

    Returns:
        (f32[N, D] positions, state with `branch` of this move).
    """
    t_prev = state.iteration - 1
    a = a_schedule(t_prev, params.n_iterations)
    a2 = a2_schedule(t_prev, params.n_iterations)
    keys = jax.random.split(key, params.n_whales)
    moved, branch = jax.vmap(move_whale, in_axes=(0, 0, None, None, None, None, None))(
        keys, state.positions, state.positions, state.leader_position, a, a2, params
    )
    moved = jnp.clip(moved, params.lower, params.upper)
    first = state.iteration == 0
    x = jnp.where(first, state.positions, moved)
    branch = jnp.where(first, -1, branch)
    return x, state.replace(branch=branch)


def tell(
    key: jax.Array, x: jax.Array, fitness: jax.Array, state: WOAState, params: WOAParams
) -> WOAState:
    """Record the evaluated population and update the leader (best ever, strict improvement).

    Args:
        key: PRNG key (unused; kept for the evosax signature).
        x: f32[N, D] the positions from `ask`; fitness: [N] their fitness.
        state: `WOAState`; params: `WOAParams`.

    Returns:
        The state after iteration `state.iteration` (iteration and n_evaluations advanced).
    """
    del key
    scores = to_score(fitness, params.maximize, state.scores.dtype)
    leader_position, leader_score = update_leader(state.leader_position, state.leader_score,
                                                  x, scores)
    return state.replace(
        positions=x,
        scores=scores,
        leader_position=leader_position,
        leader_score=leader_score,
        iteration=state.iteration + 1,
        n_evaluations=state.n_evaluations + x.shape[0],
    )


def update_leader(leader_position: jax.Array, leader_score: jax.Array, x: jax.Array,
                  scores: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The best-so-far (leader, X*) after one evaluated population: the rule, defined once.

    The best of `scores` (minimised, from `to_score`; the first of equal ones) replaces the
    leader only if strictly better, so +inf (NaN or inf fitness) never becomes the leader,
    and a tie keeps the older one. `tell` uses it for WOA, `woa_jax.search.optimize` for
    every baseline's history.

    Args:
        leader_position: f32[D] the leader so far; leader_score: f32[] its score (+inf: none).
        x: f32[N, D] the evaluated positions; scores: f32[N] their scores.

    Returns:
        (leader position f32[D], leader score f32[]).
    """
    best = jnp.argmin(scores)
    better = scores[best] < leader_score
    return (jnp.where(better, x[best], leader_position),
            jnp.where(better, scores[best], leader_score))
