"""Save/load a training state (mid-run checkpoints) and trained agents, with flax msgpack."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import jax
import numpy as np
from flax import serialization, struct

from ddpg_jax.config import DDPGConfig, HParams
from ddpg_jax.networks import Params
from ddpg_jax.train import TrainState

AGENT_FORMAT = "ddpg_jax.agent/1"


def _write_atomic(path: str | os.PathLike, data: bytes) -> None:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    tmp = p.with_name(p.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, p)


def state_to_bytes(state: TrainState) -> bytes:
    """Serialise a TrainState (msgpack via flax.serialization)."""
    return serialization.to_bytes(jax.device_get(state))


def state_from_bytes(template: TrainState, data: bytes) -> TrainState:
    """Restore a TrainState onto a template of the same structure (e.g. trainer.init(...))."""
    try:
        return serialization.from_bytes(template, data)
    except ValueError as e:  # flax: a field of the template the checkpoint lacks, or more
        raise ValueError(
            f"this checkpoint does not fit the trainer's state ({e}): it was written by "
            "another version of ddpg_jax / sim_track (e.g. one before the env state's "
            "car_scale, 2026-12-24) or with another config; start the training afresh") from e


def save_state(path: str | os.PathLike, state: TrainState) -> None:
    """Write a TrainState checkpoint atomically."""
    _write_atomic(path, state_to_bytes(state))


def load_state(path: str | os.PathLike, template: TrainState) -> TrainState:
    """Read a TrainState checkpoint (template gives the structure)."""
    return state_from_bytes(template, Path(path).read_bytes())


@struct.dataclass
class Agent:
    """Trained networks and hyperparameters of N agents (leading axis), with their config
    and the env options they were trained with (``env``: sorted (name, value) pairs of
    plain JSON values, e.g. the gearbox's hysteresis; drive them with the same)."""

    actor: Params
    critic: Params
    hp: HParams
    config: DDPGConfig = struct.field(pytree_node=False)
    env: tuple[tuple[str, Any], ...] = struct.field(pytree_node=False, default=())

    def env_options(self) -> dict[str, Any]:
        """The env options the agents were trained with, as keyword arguments."""
        return dict(self.env)

    def take(self, i: int) -> Agent:
        """Agent i alone (keeps the leading axis of size 1)."""
        sl = lambda x: x[i:i + 1]  # noqa: E731
        tm = jax.tree_util.tree_map
        return Agent(tm(sl, self.actor), tm(sl, self.critic), self.hp.take(i), self.config,
                     self.env)


def agent_from_state(state: TrainState, config: DDPGConfig,
                     env: dict[str, Any] | None = None) -> Agent:
    """The trained (main) networks and hyperparameters of every whale in a TrainState;
    ``env``: the env options of the training (recorded with the agents)."""
    return Agent(state.learner.actor, state.learner.critic, state.hp, config,
                 tuple(sorted((env or {}).items())))


def agent_to_bytes(agent: Agent) -> bytes:
    """Serialise an agent: parameters, hyperparameters, config and env options (msgpack)."""
    tree = {"format": AGENT_FORMAT,
            "actor": jax.device_get(agent.actor), "critic": jax.device_get(agent.critic),
            "hparams": agent.hp.as_dict(), "config": json.dumps(agent.config.to_dict()),
            "env": json.dumps(agent.env_options())}
    return serialization.msgpack_serialize(serialization.to_state_dict(tree))


def agent_from_bytes(data: bytes) -> Agent:
    """Inverse of agent_to_bytes (files written before env options existed: none)."""
    tree = serialization.msgpack_restore(data)
    if tree.get("format") != AGENT_FORMAT:
        raise ValueError(f"not a ddpg_jax agent file (format={tree.get('format')!r}, "
                         f"expected {AGENT_FORMAT!r})")
    as_np = lambda t: jax.tree_util.tree_map(np.asarray, t)  # noqa: E731
    h = tree["hparams"]
    hp = HParams.create(h["actor_lr"], h["critic_lr"], h["gamma"], h["tau"], h["batch_size"])
    env = json.loads(tree.get("env", "{}"))
    return Agent(as_np(tree["actor"]), as_np(tree["critic"]), hp,
                 DDPGConfig.from_dict(json.loads(tree["config"])), tuple(sorted(env.items())))


def save_agent(path: str | os.PathLike, agent: Agent) -> None:
    """Write a trained agent (.msgpack) atomically."""
    _write_atomic(path, agent_to_bytes(agent))


def load_agent(path: str | os.PathLike) -> Agent:
    """Read a trained agent written by save_agent."""
    return agent_from_bytes(Path(path).read_bytes())


def restore_template(trainer: Any, hp: HParams, key: Any = None) -> Any:
    """Shapes-only template of a trainer's state (no compute), for state_from_bytes."""
    key = jax.random.PRNGKey(0) if key is None else key
    key, hp = trainer._prep(key, hp)
    return jax.eval_shape(trainer._init, key, hp, trainer.env_params)
