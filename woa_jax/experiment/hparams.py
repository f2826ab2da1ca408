"""The search over DDPG's five hyperparameters: their labels and the named search spaces.

The names (`HP_NAMES`, in `ddpg_jax.HParams`' field order) and the reference set
(`REFERENCE_HP`, Lillicrap) are defined once, in `ddpg_jax.config`; this module adds what
only the experiment needs.
"""

from __future__ import annotations

from ddpg_jax.config import REFERENCE_HP
from woa_jax.space import Integer, LogUniform, SearchSpace, Uniform

HP_LABELS = {
    "actor_lr": "α_actor",
    "critic_lr": "α_critic",
    "gamma": "γ",
    "tau": "τ",
    "batch_size": "Batch size",
}
SPACES = ("wide", "paper")


def search_space(name: str = "wide") -> SearchSpace:
    """The named search space over (actor_lr, critic_lr, gamma, tau, batch_size).

    - "paper": the paper's Table 2 exactly: actor lr LogUniform[1e-5, 1e-4], critic lr
      LogUniform[1e-4, 1e-3], gamma Uniform[0, 1], tau Uniform[0, 1e-2], batch Integer[32, 512].
      Note the paper's reported optimum (Table 5: actor lr 7e-4, critic lr 4.6e-3) lies
      outside these ranges, so this space cannot reproduce it.
    - "wide" (the default): one decade (learning rates, tau) or a comparable margin beyond
      both the usual reference values (1e-4, 1e-3, 0.99, 1e-3, 64) and the paper's Table 5
      optimum (7e-4, 4.6e-3, 0.96, 6.7e-3, 50), none of which lies within 1 % of a bound:
      actor lr LogUniform[1e-5, 1e-2], critic lr LogUniform[1e-4, 1e-1],
      gamma Uniform[0.9, 0.999], tau LogUniform[1e-4, 5e-2], batch Integer[16, 512].
      gamma stays below 1 (an undiscounted return diverges) and above 0.9 (shorter
      horizons cannot learn a lap); tau is log-scale since its useful values span decades.

    Raises:
        ValueError: unknown name (listing the allowed ones).
    """
    if name == "paper":
        dims = {
            "actor_lr": LogUniform(1e-5, 1e-4),
            "critic_lr": LogUniform(1e-4, 1e-3),
            "gamma": Uniform(0.0, 1.0),
            "tau": Uniform(0.0, 1e-2),
            "batch_size": Integer(32, 512),
        }
    elif name == "wide":
        dims = {
            "actor_lr": LogUniform(1e-5, 1e-2),
            "critic_lr": LogUniform(1e-4, 1e-1),
            "gamma": Uniform(0.9, 0.999),
            "tau": LogUniform(1e-4, 5e-2),
            "batch_size": Integer(16, 512),
        }
    else:
        raise ValueError(f"unknown search space {name!r}; allowed: {sorted(SPACES)}")
    return SearchSpace(dims)


def search_max_batch(space: SearchSpace) -> int:
    """The search's padded minibatch: its largest batch size (or the reference's)."""
    return int(max(space.dims["batch_size"].hi, REFERENCE_HP["batch_size"]))


__all__ = ["HP_LABELS", "SPACES", "search_max_batch", "search_space"]
