"""A whale population's DDPG training as one jitted program (paper Algorithm 3, lines 5-23).

Every whale has its own networks, Adam states, replay buffer, OU noise, key and
hyperparameters; act, store and update are vmapped over whales and the env is stepped as
one batch of N cars. Hyperparameters are data (no re-trace for new whales).
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from ddpg_jax.config import DDPGConfig, HParams, bucket_of, check_hparams
from ddpg_jax.env_api import BatchEnv
from ddpg_jax.learner import Learner, all_finite, ddpg_update, learner_init
from ddpg_jax.networks import Params, actor_apply
from ddpg_jax.noise import (
    annealed_noise,
    brake_bursts,
    correlated_normal,
    explore_scale,
    ou_reset,
    ou_step,
)
from ddpg_jax.replay import Buffer, buffer_add, buffer_init, buffer_sample, buffer_sample_nstep

STATUS_NAMES = ("ok", "diverged")


@struct.dataclass
class Stats:
    """Per-whale counters and per-episode records (arrays of length n_record)."""

    total_reward: jax.Array
    steps: jax.Array
    episodes: jax.Array
    n_updates: jax.Array
    ep_reward: jax.Array
    ep_steps: jax.Array
    ep_distance: jax.Array
    ep_closs: jax.Array
    ep_aloss: jax.Array
    ep_updates: jax.Array
    rec_reward: jax.Array
    rec_steps: jax.Array
    rec_distance: jax.Array
    rec_closs: jax.Array
    rec_aloss: jax.Array
    finished: jax.Array
    diverged: jax.Array


@struct.dataclass
class TrainState:
    """Everything a population's training carries; a pytree (flax.serialization-able)."""

    hp: HParams
    key: jax.Array          # [N, 2] raw uint32 keys, one per whale
    learner: Learner        # leading whale axis on every leaf
    buffer: Buffer
    noise: jax.Array        # [N, A] OU states
    obs: jax.Array          # [N, D]
    env_state: Any
    stats: Stats


def _stats_init(n_record: int) -> Stats:
    f, i = jnp.float32(0.0), jnp.int32(0)
    rf = jnp.zeros(n_record, jnp.float32)
    nan = jnp.full(n_record, jnp.nan, jnp.float32)
    return Stats(f, i, i, i, f, i, f, f, f, i, rf, jnp.zeros(n_record, jnp.int32), rf, nan, nan,
                 jnp.bool_(False), jnp.bool_(False))


def key_data(key: Any) -> jax.Array:
    """A PRNG key or keys in one form: raw uint32 bits ([..., 2] for threefry).

    Typed keys (`jax.random.key`) give their `key_data`; raw keys (`jax.random.PRNGKey`, or
    NumPy uint32 arrays of them) are returned as a JAX array, unchanged. The one
    normalisation of keys in the project: the trainer, the evaluation, the run store's
    training ids and the executors all use it.
    """
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    if jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    return key


def whale_keys(key: Any, n: int) -> jax.Array:
    """The n per-whale raw keys (uint32 [n, 2]) of a population: one key is split into n,
    a batch of n keys (typed or raw) is taken as is.

    Raises:
        ValueError: neither one key nor n of them.
    """
    key = key_data(key)
    if key.ndim == 1:
        return jax.random.split(key, n)
    if key.ndim == 2 and key.shape[0] == n:
        return key
    raise ValueError(f"key: expected one PRNG key or a batch of {n} keys (one per whale); "
                     f"got shape {key.shape}")


def explore_action(actor: Params, obs: jax.Array, noise: jax.Array, key: jax.Array,
                   config: DDPGConfig, steps: jax.Array | int = 0, warm: jax.Array | bool = False
                   ) -> tuple[jax.Array, jax.Array]:
    """The behaviour action (Algorithm 3, line 14; see ddpg_jax.noise), clipped to the bounds.

    ``steps``: the whale's env steps so far (the exploration schedule); ``warm``: still in
    the replay warm-up (with ``warmup_actions="uniform"`` the action is then uniform in the
    action box, as SB3's learning_starts).
    """
    low, high = jnp.asarray(config.action_low), jnp.asarray(config.action_high)
    a = actor_apply(actor, obs, config)
    if config.noise == "ou":
        noise = ou_step(key, noise, config)
        if config.explore_steps is None:
            a = a + noise  # the original form (bitwise as before schedules existed)
        else:
            a = a + explore_scale(steps, config) * noise
    elif config.noise == "annealed":
        eps = explore_scale(steps, config)
        if config.noise_corr_steps is not None:
            noise = correlated_normal(jax.random.fold_in(key, 3), noise, config)
        n = annealed_noise(key, a, eps, config,
                           noise if config.noise_corr_steps is not None else None)
        if config.brake_burst_rate > 0.0:
            n, noise = brake_bursts(jax.random.fold_in(key, 2), a, n, noise, eps, config)
        a = a + n
    a = jnp.clip(a, low, high)
    if config.warmup_actions == "uniform":
        u = jax.random.uniform(jax.random.fold_in(key, 1), a.shape, jnp.float32, low, high)
        a = jnp.where(warm, u, a)
    return a, noise


def _update_stats(s: Stats, active: jax.Array, r: jax.Array, done: jax.Array, dist: jax.Array,
                  learned: jax.Array, closs: jax.Array, aloss: jax.Array, diverged_now: jax.Array,
                  invalid: jax.Array, config: DDPGConfig) -> Stats:
    """Accumulate one step of one whale; record and reset the episode when it ends.

    An episode that ends with ``invalid`` (the env's ``info["invalid"]``, e.g. TORCS in
    SCR-compatible mode after too many client timeouts) is not scored: its reward leaves
    the fitness again, it is not recorded and does not count towards ``n_episodes`` (the
    whale drives another one); its steps and updates still count.
    """
    af = active.astype(jnp.float32)
    lf = learned.astype(jnp.float32)
    s = s.replace(total_reward=s.total_reward + af * r, steps=s.steps + active,
                  n_updates=s.n_updates + learned,
                  ep_reward=s.ep_reward + af * r, ep_steps=s.ep_steps + active,
                  ep_distance=s.ep_distance + af * dist,
                  ep_closs=s.ep_closs + lf * jnp.where(learned, closs, 0.0),
                  ep_aloss=s.ep_aloss + lf * jnp.where(learned, aloss, 0.0),
                  ep_updates=s.ep_updates + learned)
    end = active & done & ~diverged_now
    void = end & invalid
    # a select, so that scored runs keep their floats exactly
    s = s.replace(total_reward=jnp.where(void, s.total_reward - s.ep_reward, s.total_reward))
    counted = end & ~void
    n_rec = s.rec_reward.shape[0]
    j = jnp.minimum(s.episodes, n_rec - 1)
    write = counted & (s.episodes < n_rec)
    nu = jnp.maximum(s.ep_updates, 1).astype(jnp.float32)
    mean_or_nan = lambda x: jnp.where(s.ep_updates > 0, x / nu, jnp.nan)  # noqa: E731
    put = lambda arr, v: arr.at[j].set(jnp.where(write, v, arr[j]))  # noqa: E731
    zero_if = lambda x: jnp.where(end, jnp.zeros_like(x), x)  # noqa: E731
    s = s.replace(
        rec_reward=put(s.rec_reward, s.ep_reward), rec_steps=put(s.rec_steps, s.ep_steps),
        rec_distance=put(s.rec_distance, s.ep_distance),
        rec_closs=put(s.rec_closs, mean_or_nan(s.ep_closs)),
        rec_aloss=put(s.rec_aloss, mean_or_nan(s.ep_aloss)),
        episodes=s.episodes + counted,
        ep_reward=zero_if(s.ep_reward), ep_steps=zero_if(s.ep_steps),
        ep_distance=zero_if(s.ep_distance), ep_closs=zero_if(s.ep_closs),
        ep_aloss=zero_if(s.ep_aloss), ep_updates=zero_if(s.ep_updates))
    if config.n_episodes is not None:
        fin = s.episodes >= config.n_episodes
        if config.max_episode_steps is not None:  # safety bound for an env that never ends
            fin = fin | (s.steps >= config.n_episodes * config.max_episode_steps)
    else:
        fin = s.steps >= config.total_steps
    return s.replace(finished=s.finished | fin, diverged=s.diverged | diverged_now)


class Trainer:
    """``make_train``'s result: ``trainer(hp, key)`` or the chunked init/run_chunk/results."""

    def __init__(self, config: DDPGConfig, benv: BatchEnv, env_params: Any):
        self.config, self.benv, self.env_params = config, benv, env_params
        self.obs_dim = int(benv.obs_dim)
        if int(benv.action_dim) != config.action_dim:
            raise ValueError(f"env action_dim={benv.action_dim} but DDPGConfig.actor_heads has "
                             f"{config.action_dim} entries; they must match")
        cap = _concrete_int(getattr(env_params, "max_steps", None))
        if (config.max_episode_steps is not None and cap is not None
                and cap != config.max_episode_steps):
            raise ValueError(f"DDPGConfig.max_episode_steps={config.max_episode_steps} but "
                             f"env_params.max_steps={cap}; they must be equal")
        self.trace_count = {"init": 0, "step": 0}
        self._init = jax.jit(self._init_impl)
        self._chunk = jax.jit(self._chunk_impl)

    # ---- one env step of the whole population -------------------------------------------
    def _step(self, st: TrainState, env_params: Any) -> TrainState:
        self.trace_count["step"] += 1
        cfg = self.config
        ks = jax.vmap(lambda k: jax.random.split(k, 4))(st.key)
        key, k_noise, k_env, k_sample = ks[:, 0], ks[:, 1], ks[:, 2], ks[:, 3]
        active = ~(st.stats.finished | st.stats.diverged)
        need = jnp.maximum(cfg.warmup_steps, st.hp.batch_size)
        a, noise = jax.vmap(explore_action, in_axes=(0, 0, 0, 0, None, 0, 0))(
            st.learner.actor, st.obs, st.noise, k_noise, cfg, st.stats.steps,
            st.buffer.size < need)
        a = jnp.where(active[:, None], a, jnp.zeros_like(a))  # finished whales send no-op
        obs, env_state, r, term, trunc, info = self.benv.step(k_env, st.env_state, a,
                                                              env_params)
        r = jnp.asarray(r, jnp.float32)
        r_learn = r if cfg.reward_scale == 1.0 else r * jnp.float32(cfg.reward_scale)
        buf = jax.vmap(buffer_add)(st.buffer, st.obs, a, r_learn, info["terminal_obs"], term,
                                   active, term | trunc)
        learn = active & (buf.size >= need)

        def update(args: tuple, n: int | None = None) -> tuple:
            lrn, b, kk = args  # n: the first n of the max_batch_size draws (a bucket)
            if cfg.n_step == 1:
                batch = jax.vmap(buffer_sample, in_axes=(0, 0, None, None))(
                    kk, b, cfg.max_batch_size, n)
            else:
                batch = jax.vmap(buffer_sample_nstep, in_axes=(0, 0, None, None, 0, None))(
                    kk, b, cfg.max_batch_size, cfg.n_step, st.hp.gamma, n)
            k_upd = jax.vmap(jax.random.fold_in, in_axes=(0, None))(kk, 1)
            new, cl, al = jax.vmap(ddpg_update, in_axes=(0, 0, 0, 0, 0, None, 0, 0))(
                lrn, batch, st.hp.gamma, st.hp.tau, st.hp.batch_size, cfg, k_upd,
                st.stats.n_updates)
            ok = jnp.isfinite(cl) & jnp.isfinite(al) & jax.vmap(all_finite)(
                (new.actor, new.critic))
            return new, cl, al, ok

        def do(args: tuple) -> tuple:
            if cfg.batch_buckets is None:
                return update(args)
            # one whale per lane group: an unbatched index, so only one branch executes
            which = bucket_of(cfg.batch_buckets, st.hp.batch_size[0])
            branches = [functools.partial(update, n=int(n)) for n in cfg.batch_buckets]
            return jax.lax.switch(which, branches, args)

        def skip(args: tuple) -> tuple:
            z = jnp.zeros(st.obs.shape[0], jnp.float32)
            return args[0], z, z, jnp.ones(z.shape, bool)

        new, cl, al, ok = jax.lax.cond(jnp.any(learn), do, skip, (st.learner, buf, k_sample))
        keep = learn & ok
        learner = jax.tree_util.tree_map(
            lambda n_, o_: jnp.where(keep.reshape((-1,) + (1,) * (n_.ndim - 1)), n_, o_),
            new, st.learner)
        diverged_now = learn & ~ok
        done = term | trunc
        invalid = jnp.asarray(info.get("invalid", jnp.zeros_like(done)), bool)
        stats = jax.vmap(_update_stats, in_axes=(0,) * 10 + (None,))(
            st.stats, active, r, done, jnp.asarray(info["distance"], jnp.float32), keep, cl, al,
            diverged_now, invalid, cfg)
        noise = jnp.where(done[:, None], ou_reset(cfg)[None], noise)
        return st.replace(key=key, learner=learner, buffer=buf, noise=noise, obs=obs,
                          env_state=env_state, stats=stats)

    # ---- jitted entry points ---------------------------------------------------------------
    def _init_impl(self, key: jax.Array, hp: HParams, env_params: Any) -> TrainState:
        self.trace_count["init"] += 1
        return in_lane_groups(lambda kh: self._init_lanes(*kh, env_params), (key, hp),
                              self.config.lane_group)

    def _init_lanes(self, key: jax.Array, hp: HParams, env_params: Any) -> TrainState:
        cfg, n = self.config, hp.actor_lr.shape[0]
        ks = jax.vmap(lambda k: jax.random.split(k, 3))(key)
        learner = jax.vmap(learner_init, in_axes=(0, None, 0, 0, None))(
            ks[:, 0], self.obs_dim, hp.actor_lr, hp.critic_lr, cfg)
        obs, env_state = self.benv.reset(ks[:, 1], env_params)
        buf = jax.vmap(lambda _: buffer_init(cfg.buffer_capacity, self.obs_dim,
                                             cfg.action_dim))(jnp.arange(n))
        stats = jax.vmap(lambda _: _stats_init(cfg.n_record))(jnp.arange(n))
        noise = jnp.broadcast_to(ou_reset(cfg), (n, cfg.action_dim))
        return TrainState(hp, ks[:, 2], learner, buf, noise, jnp.asarray(obs, jnp.float32),
                          env_state, stats)

    def _chunk_impl(self, st: TrainState, env_params: Any) -> TrainState:
        return in_lane_groups(lambda g: self._chunk_lanes(g, env_params), st,
                              self.config.lane_group)

    def _chunk_lanes(self, st: TrainState, env_params: Any) -> TrainState:
        def cond(c: tuple) -> jax.Array:
            return (c[0] < self.config.chunk_steps) & ~_all_done(c[1])

        def body(c: tuple) -> tuple:
            return c[0] + 1, self._step(c[1], env_params)

        return jax.lax.while_loop(cond, body, (jnp.int32(0), st))[1]

    # ---- public API ----------------------------------------------------------------------
    def _prep(self, key: jax.Array, hp: HParams) -> tuple[jax.Array, HParams]:
        hp = HParams.create(hp.actor_lr, hp.critic_lr, hp.gamma, hp.tau, hp.batch_size)
        check_hparams(hp, self.config)
        return whale_keys(key, hp.n), hp

    def init(self, key: jax.Array, hp: HParams) -> TrainState:
        """Fresh population state (Algorithm 3, lines 6-9) for one key or N whale keys."""
        key, hp = self._prep(key, hp)
        return self._init(key, hp, self.env_params)

    def run_chunk(self, state: TrainState) -> TrainState:
        """Advance every whale by ``config.chunk_steps`` env steps (or until all are done)."""
        return self._chunk(state, self.env_params)

    def is_done(self, state: TrainState) -> bool:
        """True when every whale has finished its budget or diverged."""
        return bool(_all_done(state))

    def progress(self, state: TrainState) -> dict[str, np.ndarray]:
        """Per-whale episodes done, env steps, updates, finished and diverged flags."""
        s = jax.device_get(state.stats)
        return {"episodes": np.asarray(s.episodes), "steps": np.asarray(s.steps),
                "updates": np.asarray(s.n_updates), "finished": np.asarray(s.finished),
                "diverged": np.asarray(s.diverged)}

    def explore_eps(self, state: TrainState) -> np.ndarray:
        """Each whale's exploration scale eps now (ddpg_jax.noise.explore_scale; [N])."""
        steps = jax.device_get(state.stats.steps)
        return np.asarray(jax.vmap(lambda s: explore_scale(s, self.config))(steps))

    def results(self, state: TrainState) -> dict[str, np.ndarray]:
        """Per-whale fitness and curves as NumPy (see ``results_from_stats``)."""
        return results_from_stats(state.stats)

    def run(self, hp: HParams, key: jax.Array) -> TrainState:
        """The whole training (init, then run_chunk until done); returns the final state."""
        state = self.init(key, hp)
        while not self.is_done(state):
            state = self.run_chunk(state)
        return state

    def __call__(self, hp: HParams, key: jax.Array) -> dict[str, np.ndarray]:
        """Train the population to the end and return ``results``."""
        return self.results(self.run(hp, key))


def _concrete_int(x: Any) -> int | None:
    """x as a Python int if it is a concrete integer scalar, else None."""
    try:
        a = np.asarray(x)
    except Exception:
        return None
    return int(a) if a.shape == () and np.issubdtype(a.dtype, np.integer) else None


def in_lane_groups(fn: Any, tree: Any, k: int | None) -> Any:
    """fn over consecutive groups of k whales (leading axis of every leaf), one at a time.

    Every full group runs in the same loop body, a batch of exactly k lanes; a shorter last
    group runs on its own. So a whale's numerics depend only on its group, not on the
    population size. k None: fn(tree).
    """
    n = jax.tree_util.tree_leaves(tree)[0].shape[0]
    if k is None:
        return fn(tree)
    g = n // k
    tmap = jax.tree_util.tree_map
    parts = []
    if g:
        head = tmap(lambda x: x[:g * k].reshape((g, k) + x.shape[1:]), tree)
        out = jax.eval_shape(fn, tmap(lambda x: x[0], head))
        out = tmap(lambda s: jnp.zeros((g,) + s.shape, s.dtype), out)

        def body(i: jax.Array, acc: Any) -> Any:
            y = fn(tmap(lambda x: jax.lax.dynamic_index_in_dim(x, i, keepdims=False), head))
            return tmap(lambda a, v: jax.lax.dynamic_update_index_in_dim(a, v, i, 0), acc, y)

        # an opaque trip count keeps XLA from unrolling a 1-group loop into other code
        trips = jax.lax.optimization_barrier(jnp.int32(g))
        out = jax.lax.fori_loop(0, trips, body, out)
        parts.append(tmap(lambda x: x.reshape((g * k,) + x.shape[2:]), out))
    if g * k < n:
        parts.append(fn(tmap(lambda x: x[g * k:], tree)))
    if len(parts) == 1:
        return parts[0]
    return tmap(lambda a, b: jnp.concatenate([a, b]), *parts)


def _all_done(st: TrainState) -> jax.Array:
    return jnp.all(st.stats.finished | st.stats.diverged)


def results_from_stats(stats: Stats) -> dict[str, np.ndarray]:
    """NumPy results per whale [N] / [N, E].

    fitness: total reward over the whole training (the paper's fitness), -inf if diverged;
    episode_reward/steps/distance/critic_loss/actor_loss: per recorded episode (losses are
    the episode's mean over its updates, NaN before learning starts), valid where
    episode_mask; status: "ok" or "diverged".
    """
    s = jax.device_get(stats)
    div = np.asarray(s.diverged)
    n_rec = s.rec_reward.shape[-1]
    mask = np.arange(n_rec)[None, :] < np.minimum(np.asarray(s.episodes), n_rec)[:, None]
    return {
        "fitness": np.where(div, -np.inf, np.asarray(s.total_reward, np.float64)),
        "total_reward": np.asarray(s.total_reward),
        "episodes": np.asarray(s.episodes), "steps": np.asarray(s.steps),
        "updates": np.asarray(s.n_updates),
        "episode_reward": np.asarray(s.rec_reward), "episode_steps": np.asarray(s.rec_steps),
        "episode_distance": np.asarray(s.rec_distance),
        "episode_critic_loss": np.asarray(s.rec_closs),
        "episode_actor_loss": np.asarray(s.rec_aloss), "episode_mask": mask,
        "status": np.array([STATUS_NAMES[int(d)] for d in div]),
        "diverged": div,
    }


def make_train(config: DDPGConfig, benv: BatchEnv, env_params: Any) -> Trainer:
    """Build the population trainer of N whales on ``benv`` (one jitted program).

    ``trainer(hp, key)`` trains every whale to the end and returns its results;
    ``init`` / ``run_chunk`` / ``is_done`` / ``progress`` / ``results`` run the same training
    in chunks (progress, checkpoints, bitwise resume).

    Args:
      config: frozen DDPGConfig (shapes, budget, noise).
      benv: a batched env (``ddpg_jax.env_api``), N cars for N whales.
      env_params: the env's params, shared by all cars.
    Returns:
      A Trainer; hyperparameters and keys are data (no re-trace between populations).
    """
    return Trainer(config, benv, env_params)
