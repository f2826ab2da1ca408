"""Static configuration (shapes, loop lengths) and per-whale hyperparameters of DDPG."""

from __future__ import annotations

import dataclasses
from typing import Any

import jax.numpy as jnp
import numpy as np
from flax import struct

HEADS = ("tanh", "sigmoid", "linear")
NOISE_KINDS = ("ou", "annealed", "none")  # see ddpg_jax.noise
WARMUP_ACTIONS = ("policy", "uniform")

# Ornstein-Uhlenbeck defaults, per action dimension (steer, accel, brake).
# Default: the standard process of Lillicrap et al. 2016 (the paper's reference [14], whose
# hyperparameters are the paper's "reference" set): theta=0.15, sigma=0.2, mu=0, dt=1.
OU_LILLICRAP = dict(ou_theta=(0.15, 0.15, 0.15), ou_mu=(0.0, 0.0, 0.0), ou_sigma=(0.2, 0.2, 0.2))
# The values of the common DDPG-on-TORCS code (the paper's reference [45], yanpanlau's
# DDPG-Keras-Torcs): steer (0.6, 0, 0.3), accel (1.0, 0.5, 0.1), brake (1.0, -0.1, 0.05).
# There they are applied to the action itself; here they drive a proper OU state (dt=1),
# which with theta=1 is white noise around mu (a bias towards throttle, away from the brake).
OU_TORCS = dict(ou_theta=(0.6, 1.0, 1.0), ou_mu=(0.0, 0.5, -0.1), ou_sigma=(0.3, 0.1, 0.05))


@struct.dataclass
class HParams:
    """The five hyperparameters the WOA tunes, each with a leading whale axis [N].

    Order of the WOA search space: actor_lr, critic_lr, gamma, tau, batch_size.
    """

    actor_lr: jnp.ndarray
    critic_lr: jnp.ndarray
    gamma: jnp.ndarray
    tau: jnp.ndarray
    batch_size: jnp.ndarray

    @classmethod
    def create(cls, actor_lr: Any, critic_lr: Any, gamma: Any, tau: Any, batch_size: Any
               ) -> HParams:
        """Build HParams with canonical dtypes (f32, batch_size i32) and a whale axis."""
        f = lambda x: jnp.atleast_1d(jnp.asarray(x, dtype=jnp.float32))  # noqa: E731
        bs = jnp.asarray(batch_size)
        if jnp.issubdtype(bs.dtype, jnp.floating):
            bs = jnp.rint(bs)
        hp = cls(f(actor_lr), f(critic_lr), f(gamma), f(tau),
                 jnp.atleast_1d(jnp.asarray(bs, dtype=jnp.int32)))
        n = {x.shape for x in (hp.actor_lr, hp.critic_lr, hp.gamma, hp.tau, hp.batch_size)}
        if len(n) != 1 or len(next(iter(n))) != 1:
            raise ValueError(f"HParams fields must all have shape [N]; got shapes {sorted(n)}")
        return hp

    @classmethod
    def reference(cls, n: int = 1, batch_size: Any = None) -> HParams:
        """The paper's reference set (Lillicrap; Table 5) for n whales; ``batch_size``
        (ints [n]) replaces its 64."""
        values = {k: [v] * n for k, v in REFERENCE_HP.items()}
        if batch_size is not None:
            values["batch_size"] = batch_size
        return cls.create(**values)

    @property
    def n(self) -> int:
        """Number of whales."""
        return int(self.actor_lr.shape[0])

    def as_dict(self) -> dict[str, np.ndarray]:
        """NumPy dict in the WOA search-space order."""
        return {k: np.asarray(getattr(self, k)) for k in HP_NAMES}

    def take(self, i: int | slice) -> HParams:
        """A sub-population (keeps the whale axis)."""
        sl = i if isinstance(i, slice) else slice(i, i + 1)
        return HParams(*(getattr(self, k)[sl] for k in HP_NAMES))


# The hyperparameters' names in HParams' field order (the WOA search space's order), and
# the paper's reference set: Lillicrap et al. (2016), Table 5.
HP_NAMES = tuple(f.name for f in dataclasses.fields(HParams))
REFERENCE_HP = {"actor_lr": 1e-4, "critic_lr": 1e-3, "gamma": 0.99, "tau": 1e-3, "batch_size": 64}


@dataclasses.dataclass(frozen=True)
class DDPGConfig:
    """Everything that fixes a shape or a loop length (hashable, static under jit).

    Budget: set ``n_episodes`` (the paper's form: each whale trains that many episodes, each
    capped by the env's own ``max_steps``; whales that finish stop learning and wait) or
    ``total_steps`` (every whale runs exactly that many env steps), not both.

    ``lane_group``: None trains the population as one vmapped batch of N lanes. An integer k
    trains it as consecutive groups of k whales (the last group may be shorter), each group
    one vmapped batch of k lanes inside the same jitted program. XLA's CPU code, and so the
    last bits of a whale's floats, depend on the batch width; with groups of k a whale's
    results depend only on its group, so any split of the population into chunks of a
    multiple of k (Ray tasks, sub-populations) is bitwise the whole population.

    ``batch_buckets``: None samples every whale's minibatch at ``max_batch_size`` and masks
    it to the whale's own size (its cost is the largest batch's). A tuple of increasing
    sizes ending at ``max_batch_size`` (``ddpg_jax.config.batch_ladder``) compiles the update
    once per size; each step runs only the branch of the smallest bucket >= the whale's batch
    (a ``lax.switch`` on an unbatched index, so needs ``lane_group=1``). The whale's samples
    are the first ``bucket`` of the same ``max_batch_size`` draws and the loss is still the
    mean over exactly its own ``b``; only the reduction's rounding differs from None.

    Learning remedies, all off by default (the paper's DDPG): ``brake_burst_*`` (annealed
    noise: bursts of brake exploration, ``ddpg_jax.noise``), ``actor_preact_penalty``
    (``ddpg_jax.losses.actor_loss``), ``reward_scale`` (rewards stored in the replay are
    multiplied by it; the recorded episode rewards, the fitness, are not) and
    ``target_noise``/``target_noise_clip`` (TD3's target policy smoothing,
    ``ddpg_jax.losses.td_target``), ``twin_critics`` (TD3's clipped double-Q: two critics
    of the same shape, the TD target takes the smaller, the actor follows the first) and
    ``policy_delay`` (TD3: the actor and both targets move on every d-th update only),
    ``n_step`` (n-step TD targets: ``ddpg_jax.replay.buffer_sample_nstep``) and
    ``pedal_head`` (``ddpg_jax.networks.actor_output``: the actor's accel and brake come from
    one tanh output, accel = max(p, 0), brake = max(-p, 0), so a driving actor brakes exactly
    0; with two sigmoids a brake of exactly 0 needs a saturated head).
    """

    actor_hidden: tuple[int, ...] = (300, 300)      # Table 3
    critic_hidden: tuple[int, int] = (600, 600)     # Table 3; the action enters layer 2
    actor_heads: tuple[str, ...] = ("tanh", "sigmoid", "sigmoid")  # steer, accel, brake
    final_init: float | str = 3e-3                  # output layers U[-3e-3, 3e-3] (Table 3);
    #                                                 "fan_in": U[+-1/sqrt(fan_in)] (PyTorch's)
    action_low: tuple[float, ...] = (-1.0, 0.0, 0.0)
    action_high: tuple[float, ...] = (1.0, 1.0, 1.0)
    buffer_capacity: int = 100_000
    max_batch_size: int = 512                       # Table 2 upper bound; padded minibatch
    warmup_steps: int = 1_000                       # env steps per whale before learning
    ou_theta: tuple[float, ...] = OU_LILLICRAP["ou_theta"]
    ou_mu: tuple[float, ...] = OU_LILLICRAP["ou_mu"]
    ou_sigma: tuple[float, ...] = OU_LILLICRAP["ou_sigma"]
    ou_dt: float = 1.0
    noise: str = "ou"                               # ou | annealed | none (ddpg_jax.noise)
    explore_steps: int | None = None                # eps 1 -> 0 over these steps; None: 1
    stochastic_brake: float = 0.0                   # annealed: P(brake explored as below)
    brake_explore: tuple[float, float, float] = (1.0, 0.2, 0.1)  # its (theta, mu, sigma)
    brake_burst_rate: float = 0.0                   # annealed: P(a brake burst starts) * eps
    brake_burst_steps: int = 25                     # a burst's length (env steps)
    brake_burst: tuple[float, float, float] = (1.0, 0.5, 0.2)  # its (theta, mu, sigma)
    noise_corr_steps: tuple[float, ...] | None = None  # annealed: N's correlation time
    actor_preact_penalty: float = 0.0               # actor loss + c mean(pre-activation^2)
    reward_scale: float = 1.0                       # rewards stored in the replay times this
    target_noise: float = 0.0                       # TD3 target smoothing (x half-range)
    target_noise_clip: float = 0.5                  # its clip (x half-range)
    twin_critics: bool = False                      # TD3 clipped double-Q (ddpg_jax.losses)
    policy_delay: int = 1                           # TD3: actor + targets every d-th update
    n_step: int = 1                                 # rewards summed per TD target (replay)
    pedal_head: bool = False                        # one tanh pedal: accel (> 0) | brake (< 0)
    warmup_actions: str = "policy"                  # policy (+ noise) | uniform (as SB3)
    n_episodes: int | None = 100
    max_episode_steps: int | None = None            # expected env cap; checked if env has it
    total_steps: int | None = None
    max_recorded_episodes: int | None = None        # default: n_episodes (or 1000)
    chunk_steps: int = 1_000                        # env steps per run_chunk call
    lane_group: int | None = None                   # whales per compiled group (see below)
    batch_buckets: tuple[int, ...] | None = None    # minibatch sizes compiled (see below)

    def __post_init__(self) -> None:
        def bad(field: str, allowed: str) -> None:
            raise ValueError(f"DDPGConfig.{field}={getattr(self, field)!r}; allowed: {allowed}")

        if (self.n_episodes is None) == (self.total_steps is None):
            raise ValueError("DDPGConfig: set exactly one of n_episodes (paper form) and "
                             f"total_steps; got n_episodes={self.n_episodes}, "
                             f"total_steps={self.total_steps}")
        for f in ("buffer_capacity", "max_batch_size", "chunk_steps"):
            if int(getattr(self, f)) < 1:
                bad(f, "an integer >= 1")
        for f in ("n_episodes", "total_steps", "max_recorded_episodes", "max_episode_steps",
                  "lane_group", "explore_steps"):
            v = getattr(self, f)
            if v is not None and int(v) < 1:
                bad(f, "None or an integer >= 1")
        if self.warmup_steps < 0:
            bad("warmup_steps", "an integer >= 0")
        if self.batch_buckets is not None:
            b = tuple(int(x) for x in self.batch_buckets)
            if (not b or min(b) < 1 or list(b) != sorted(set(b))
                    or b[-1] != self.max_batch_size):
                bad("batch_buckets", f"None or increasing sizes >= 1 ending at max_batch_size="
                    f"{self.max_batch_size}")
            if self.lane_group != 1:
                bad("batch_buckets", "None unless lane_group=1 (a bucket is chosen per whale "
                    "at run time, which needs a lane group of one whale)")
        if len(self.critic_hidden) != 2:
            bad("critic_hidden", "two widths (the action enters the second layer)")
        if not self.actor_hidden or min(self.actor_hidden) < 1 or min(self.critic_hidden) < 1:
            bad("actor_hidden", "non-empty tuples of widths >= 1")
        if self.noise not in NOISE_KINDS:
            bad("noise", " | ".join(NOISE_KINDS))
        if self.warmup_actions not in WARMUP_ACTIONS:
            bad("warmup_actions", " | ".join(WARMUP_ACTIONS))
        if not 0.0 <= self.stochastic_brake <= 1.0:
            bad("stochastic_brake", "a probability in [0, 1]")
        if self.stochastic_brake > 0.0 and self.noise != "annealed":
            bad("stochastic_brake", "0 unless noise='annealed'")
        for f in ("brake_explore", "brake_burst"):
            if len(getattr(self, f)) != 3:
                bad(f, "three values (theta, mu, sigma)")
        if not 0.0 <= self.brake_burst_rate <= 1.0:
            bad("brake_burst_rate", "a probability in [0, 1]")
        if self.brake_burst_rate > 0.0 and self.noise != "annealed":
            bad("brake_burst_rate", "0 unless noise='annealed'")
        if self.noise_corr_steps is not None:
            c = tuple(self.noise_corr_steps)
            if len(c) != len(self.actor_heads) or min(c) < 0.0:
                bad("noise_corr_steps", f"None or {len(self.actor_heads)} correlation times "
                    ">= 0 in env steps (0: white, the reference code's)")
            if self.noise != "annealed":
                bad("noise_corr_steps", "None unless noise='annealed'")
            if self.brake_burst_rate > 0.0:
                bad("noise_corr_steps", "None with brake bursts (both use the noise state)")
        if int(self.brake_burst_steps) < 1:
            bad("brake_burst_steps", "an integer >= 1")
        if not self.reward_scale > 0.0:
            bad("reward_scale", "a float > 0 (the replay's rewards are multiplied by it; the "
                "recorded episode rewards are not)")
        if not self.actor_preact_penalty >= 0.0:
            bad("actor_preact_penalty", "a float >= 0")
        if not self.target_noise >= 0.0:
            bad("target_noise", "a float >= 0 (0: no target smoothing, the paper's DDPG)")
        if not self.target_noise_clip > 0.0:
            bad("target_noise_clip", "a float > 0")
        if not isinstance(self.twin_critics, bool):
            bad("twin_critics", "True or False")
        if isinstance(self.policy_delay, bool) or int(self.policy_delay) != self.policy_delay \
                or self.policy_delay < 1:
            bad("policy_delay", "an integer >= 1 (1: the paper's DDPG, 2: TD3's)")
        if not isinstance(self.pedal_head, bool):
            bad("pedal_head", "True or False")
        if self.pedal_head and tuple(self.actor_heads) != ("tanh", "sigmoid", "sigmoid"):
            bad("pedal_head", "False unless actor_heads is (steer, accel, brake) = ('tanh', "
                "'sigmoid', 'sigmoid')")
        if isinstance(self.n_step, bool) or int(self.n_step) != self.n_step or self.n_step < 1:
            bad("n_step", "an integer >= 1 (1: the paper's one-step TD target)")
        if self.final_init != "fan_in" and not (
                isinstance(self.final_init, int | float) and self.final_init > 0.0):
            bad("final_init", "a float > 0 (half-width of the output layers' uniform init) "
                "or 'fan_in'")
        for h in self.actor_heads:
            if h not in HEADS:
                bad("actor_heads", f"a tuple of {HEADS}")
        a = len(self.actor_heads)
        for f in ("action_low", "action_high", "ou_theta", "ou_mu", "ou_sigma"):
            if len(getattr(self, f)) != a:
                bad(f, f"a tuple of length {a} (one per action dimension, as actor_heads)")

    @property
    def action_dim(self) -> int:
        """Number of action dimensions."""
        return len(self.actor_heads)

    @property
    def actor_outputs(self) -> int:
        """Width of the actor's output layer (``pedal_head``: one less than the action)."""
        return self.action_dim - 1 if self.pedal_head else self.action_dim

    @property
    def n_record(self) -> int:
        """Length of the per-episode record arrays."""
        if self.max_recorded_episodes is not None:
            return int(self.max_recorded_episodes)
        return int(self.n_episodes) if self.n_episodes is not None else 1000

    def replace(self, **changes: Any) -> DDPGConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (for serialisation)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DDPGConfig:
        """Inverse of to_dict (lists become tuples)."""
        names = {f.name for f in dataclasses.fields(cls)}
        kw = {k: tuple(v) if isinstance(v, list | tuple) else v for k, v in d.items()
              if k in names}
        return cls(**kw)


def batch_ladder(max_batch: int, step: int = 32) -> tuple[int, ...]:
    """Minibatch buckets step, 2 step, ... up to max_batch (which is always the last)."""
    if step < 1:
        raise ValueError(f"batch_ladder: step={step}; allowed: an integer >= 1")
    return tuple(range(step, max_batch, step)) + (int(max_batch),)


def bucket_of(buckets: tuple[int, ...], batch_size: Any) -> Any:
    """Index of the smallest bucket >= batch_size (jnp; batch_size <= buckets[-1])."""
    sizes = jnp.asarray(buckets, jnp.int32)
    return jnp.searchsorted(sizes, jnp.asarray(batch_size).astype(jnp.int32))


def check_hparams(hp: HParams, config: DDPGConfig) -> None:
    """Raise a clear error for out-of-range concrete hyperparameters."""
    try:
        d = hp.as_dict()
    except Exception:  # traced values: nothing to check
        return
    bs = d["batch_size"]
    if np.any(bs < 1) or np.any(bs > config.max_batch_size):
        raise ValueError(f"HParams.batch_size={bs.tolist()}; allowed: 1..max_batch_size="
                         f"{config.max_batch_size} (raise DDPGConfig.max_batch_size)")
    if np.any(bs > config.buffer_capacity):
        raise ValueError(f"HParams.batch_size={bs.tolist()} exceeds buffer_capacity")
    for k in ("gamma", "tau"):
        if np.any(d[k] < 0) or np.any(d[k] > 1):
            raise ValueError(f"HParams.{k}={d[k].tolist()}; allowed: [0, 1]")
    for k in ("actor_lr", "critic_lr"):
        if np.any(d[k] < 0):
            raise ValueError(f"HParams.{k}={d[k].tolist()}; allowed: >= 0")
