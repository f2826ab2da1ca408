"""Functional DDPG (Lillicrap et al.; the paper's Section 4) for a whole whale population."""

from ddpg_jax.config import (
    HP_NAMES,
    OU_LILLICRAP,
    OU_TORCS,
    REFERENCE_HP,
    DDPGConfig,
    HParams,
    batch_ladder,
)
from ddpg_jax.env_api import BatchEnv, vmap_env
from ddpg_jax.train import Trainer, TrainState, make_train

__all__ = ["DDPGConfig", "HParams", "HP_NAMES", "REFERENCE_HP", "batch_ladder", "OU_LILLICRAP",
           "OU_TORCS", "BatchEnv", "vmap_env", "Trainer", "TrainState", "make_train"]
