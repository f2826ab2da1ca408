"""Test oracle: an independent plain-NumPy loop transcription of the reference WOA.m.

Written from the authors' MATLAB code (loop over iterations, whales and dimensions, one
scalar r1, r2, l, p per whale, random whale drawn per dimension, clip then evaluate), with
NumPy's random generator, so it shares no code and no random stream with `woa_jax`.
`inplace=True` keeps the reference's in-place sweep (a random whale may already have moved
this iteration); `inplace=False` moves every whale from the iteration's snapshot, as the
vectorised implementation does. `a_start` exists only to build a deliberately wrong oracle
(a test must be able to tell it apart).
"""

from __future__ import annotations

import math

import numpy as np


def woa_numpy(
    fobj,
    lb: np.ndarray,
    ub: np.ndarray,
    n_whales: int,
    max_iter: int,
    rng: np.random.Generator,
    *,
    inplace: bool = False,
    a_start: float = 2.0,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Minimise `fobj` (one position [D] -> float) over [lb, ub].

    Returns:
        (leader score, leader position [D], convergence curve [max_iter]).
    """
    lb = np.asarray(lb, dtype=np.float64)
    ub = np.asarray(ub, dtype=np.float64)
    dim = lb.shape[0]
    positions = lb + rng.random((n_whales, dim)) * (ub - lb)
    leader_pos = (lb + ub) / 2.0
    leader_score = math.inf
    curve = np.zeros(max_iter)
    for t in range(max_iter):
        for i in range(n_whales):
            positions[i] = np.minimum(np.maximum(positions[i], lb), ub)
            fitness = float(fobj(positions[i]))
            if not math.isfinite(fitness):
                fitness = math.inf
            if fitness < leader_score:
                leader_score = fitness
                leader_pos = positions[i].copy()
        a = a_start - t * (a_start / max_iter)
        a2 = -1.0 + t * (-1.0 / max_iter)
        source = positions if inplace else positions.copy()
        for i in range(n_whales):
            r1 = rng.random()
            r2 = rng.random()
            big_a = 2.0 * a * r1 - a
            big_c = 2.0 * r2
            b = 1.0
            l = (a2 - 1.0) * rng.random() + 1.0
            p = rng.random()
            for j in range(dim):
                x_ij = source[i, j]
                if p < 0.5:
                    if abs(big_a) >= 1.0:
                        k = math.floor(n_whales * rng.random())
                        x_rand = source[k, j]
                        positions[i, j] = x_rand - big_a * abs(big_c * x_rand - x_ij)
                    else:
                        positions[i, j] = leader_pos[j] - big_a * abs(
                            big_c * leader_pos[j] - x_ij
                        )
                else:
                    d = abs(leader_pos[j] - x_ij)
                    positions[i, j] = (
                        d * math.exp(b * l) * math.cos(l * 2.0 * math.pi) + leader_pos[j]
                    )
        curve[t] = leader_score
    return leader_score, leader_pos, curve
