"""Real TORCS as a backend: our SCR robot (C++, GPL), headless launcher, client and envs.

Install once with ``python -m torcs_bridge.install``. ``make_batch_env`` gives the batched
functional env (one native step for N cars), ``TorcsEnv`` the gymnasium env; see
docs/interfaces.md ("Batched env").
"""

from __future__ import annotations

from typing import Any

import gymnasium as _gym

for _id, _track in (("Torcs-Aalborg-v0", "aalborg"), ("Torcs-Alpine1-v0", "alpine-1")):
    if _id not in _gym.registry:
        _gym.register(_id, entry_point="torcs_bridge.gym_env:TorcsEnv", kwargs={"track": _track})

__all__ = ["TorcsBatchEnv", "TorcsEnv", "TorcsParams", "check_installed", "make_batch_env",
           "pool_stats"]


def __getattr__(name: str) -> Any:
    # lazy: `python -m torcs_bridge.install` must not import JAX
    if name in ("TorcsBatchEnv", "TorcsParams", "check_installed", "make_batch_env",
                "pool_stats"):
        from torcs_bridge import batch_env

        return getattr(batch_env, name)
    if name == "TorcsEnv":
        from torcs_bridge.gym_env import TorcsEnv

        return TorcsEnv
    raise AttributeError(f"module 'torcs_bridge' has no attribute {name!r}")
