"""Population semantics: whale == single run, no re-trace, divergence isolation, budgets,
checkpoint/resume."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddpg_jax
from ddpg_jax import DDPGConfig, HParams
from ddpg_jax import checkpoint as ck
from ddpg_jax.probe_envs import BanditEnv, CountdownEnv, RandomLengthEnv

CFG = DDPGConfig(actor_hidden=(16, 16), critic_hidden=(32, 32), buffer_capacity=256,
                 max_batch_size=32, warmup_steps=16, n_episodes=12, chunk_steps=20)
HP = HParams.create([1e-3, 3e-4, 2e-3], [1e-3, 2e-3, 5e-4], [0.9, 0.95, 0.8],
                    [0.01, 0.05, 0.002], [32, 8, 17])
KEYS = jax.random.split(jax.random.PRNGKey(42), 3)


class CountingEnv(RandomLengthEnv):
    """RandomLengthEnv that counts how often its step is traced."""

    traces = 0

    def step(self, key, state, action, params):
        CountingEnv.traces += 1
        return super().step(key, state, action, params)


@pytest.fixture(scope="module")
def trainer():
    env = ddpg_jax.vmap_env(CountingEnv(horizon=12, p_end=0.15))
    return ddpg_jax.make_train(CFG, env, env.default_params())


@pytest.fixture(scope="module")
def full(trainer):
    return trainer.run(HP, KEYS)


def _leaves_equal(a, b, i=None, j=None):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    for x, y in zip(la, lb, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        x = x if i is None else x[i]
        y = y if j is None else y[j]
        if not np.array_equal(x, y, equal_nan=True):
            return False
    return True


def test_population_equals_single_whale_runs(trainer, full):
    res = trainer.results(full)
    assert len(set(res["steps"].tolist())) > 1  # whales ran different numbers of steps
    for i in range(3):
        single = trainer.run(HP.take(i), KEYS[i:i + 1])
        r1 = trainer.results(single)
        np.testing.assert_array_equal(r1["episode_steps"][0], res["episode_steps"][i])
        np.testing.assert_array_equal(r1["steps"][0], res["steps"][i])
        np.testing.assert_allclose(r1["fitness"][0], res["fitness"][i], rtol=1e-6)
        np.testing.assert_allclose(r1["episode_critic_loss"][0], res["episode_critic_loss"][i],
                                   rtol=1e-4, atol=1e-6)
        for x, y in zip(jax.tree_util.tree_leaves(single.learner),
                        jax.tree_util.tree_leaves(full.learner), strict=True):
            # vmapped (batched) vs plain matmuls may differ in the last ulp on XLA:CPU
            np.testing.assert_allclose(np.asarray(x)[0], np.asarray(y)[i], rtol=1e-4, atol=1e-6)
        assert np.asarray(single.learner.actor_opt.count)[0] == \
            np.asarray(full.learner.actor_opt.count)[i]


def test_whales_are_independent_lanes_bitwise(trainer, full):
    perm = np.array([2, 0, 1])
    hp = jax.tree_util.tree_map(lambda x: x[perm], HP)
    out = trainer.run(hp, KEYS[perm])
    for j, i in enumerate(perm):
        assert _leaves_equal(out, full, j, i)


def test_no_retrace_for_new_hparams_and_between_chunks(trainer, full):
    before = dict(trainer.trace_count), CountingEnv.traces
    hp2 = HParams.create([5e-4, 1e-4, 1e-3], [2e-3, 1e-3, 1e-3], [0.5, 0.99, 0.9],
                         [0.1, 0.001, 0.01], [4, 32, 1])
    trainer.run(hp2, jax.random.PRNGKey(7))
    st = trainer.init(jax.random.PRNGKey(8), hp2)
    st = trainer.run_chunk(st)
    n_chunk = dict(trainer.trace_count), CountingEnv.traces
    st = trainer.run_chunk(st)
    st = trainer.init(jax.random.PRNGKey(9), HP)
    st = trainer.run_chunk(trainer.run_chunk(st))
    assert (dict(trainer.trace_count), CountingEnv.traces) == n_chunk
    assert trainer.trace_count["init"] <= before[0]["init"] + 1  # the jitted init, once


def test_chunked_equals_one_call_and_resume_is_bitwise(trainer, full, tmp_path):
    st = trainer.run_chunk(trainer.init(KEYS, HP))
    prog = trainer.progress(st)
    assert prog["steps"].max() == CFG.chunk_steps and not trainer.is_done(st)
    ck.save_state(tmp_path / "ckpt.msgpack", st)
    while not trainer.is_done(st):
        st = trainer.run_chunk(st)
    assert _leaves_equal(st, full)
    restored = ck.load_state(tmp_path / "ckpt.msgpack", ck.restore_template(trainer, HP))
    while not trainer.is_done(restored):
        restored = trainer.run_chunk(restored)
    assert _leaves_equal(restored, st)


def test_a_checkpoint_of_another_version_says_so(trainer, tmp_path):
    from flax import serialization

    st = trainer.init(KEYS, HP)
    tree = serialization.to_state_dict(jax.device_get(st))
    del tree["env_state"]["t"]  # as a state written before a field was added
    with pytest.raises(ValueError, match="another version of ddpg_jax / sim_track"):
        ck.state_from_bytes(ck.restore_template(trainer, HP), serialization.msgpack_serialize(tree))


def test_episode_budget_finished_whales_wait(trainer, full):
    res = trainer.results(full)
    np.testing.assert_array_equal(res["episodes"], CFG.n_episodes)
    assert res["episode_mask"].all()
    np.testing.assert_array_equal(res["episode_steps"].sum(1), res["steps"])
    np.testing.assert_allclose(res["episode_reward"].sum(1), res["fitness"], rtol=1e-6)
    np.testing.assert_allclose(res["episode_distance"], res["episode_steps"])  # 1 m per step
    assert (res["status"] == "ok").all()
    # after finishing, a whale does not change although the others go on
    st = trainer.init(KEYS, HP)
    while not np.asarray(st.stats.finished).any():
        st = trainer.run_chunk(st)
    i = int(np.argmax(np.asarray(st.stats.finished)))
    assert not trainer.is_done(st)  # (episode lengths 62, 81, 78 steps; chunks of 20)
    assert _leaves_equal(st.learner, full.learner, i, i)
    assert _leaves_equal(st.stats, full.stats, i, i)


def test_total_steps_budget():
    cfg = DDPGConfig(actor_hidden=(8,), critic_hidden=(8, 8), buffer_capacity=64,
                     max_batch_size=8, warmup_steps=4, n_episodes=None, total_steps=37,
                     max_recorded_episodes=50, chunk_steps=16)
    env = ddpg_jax.vmap_env(BanditEnv(obs_dim=5))
    tr = ddpg_jax.make_train(cfg, env, env.default_params())
    res = tr(HParams.create([1e-3] * 2, [1e-3] * 2, [0.9] * 2, [0.01] * 2, [8, 2]),
             jax.random.PRNGKey(0))
    np.testing.assert_array_equal(res["steps"], 37)
    np.testing.assert_array_equal(res["episodes"], 37)
    # learning starts once max(warmup, own batch size) transitions are stored: 8 and 4
    np.testing.assert_array_equal(res["updates"], [37 - 8 + 1, 37 - 4 + 1])
    assert np.isnan(res["episode_critic_loss"][0, :7]).all()
    assert np.isnan(res["episode_critic_loss"][1, :3]).all()
    assert np.isfinite(res["episode_critic_loss"][0, 7:37]).all()
    assert np.isfinite(res["episode_critic_loss"][1, 3:37]).all()
    assert res["episode_mask"][:, :37].all() and not res["episode_mask"][:, 37:].any()


def test_diverging_whale_is_isolated(trainer, full):
    bad = HParams(HP.actor_lr, HP.critic_lr.at[1].set(1e30), HP.gamma, HP.tau, HP.batch_size)
    out = trainer.run(bad, KEYS)
    res = trainer.results(out)
    assert res["status"].tolist() == ["ok", "diverged", "ok"]
    assert res["fitness"][1] == -np.inf and np.isfinite(res["fitness"][[0, 2]]).all()
    assert res["updates"][1] <= 1 and res["steps"][1] < res["steps"][0]
    assert all(np.isfinite(np.asarray(x)[1]).all()
               for x in jax.tree_util.tree_leaves((out.learner.actor, out.learner.critic)))
    for i in (0, 2):  # bit-identical to the healthy population's whales
        assert _leaves_equal((out.learner, out.stats, out.buffer, out.hp),
                             (full.learner, full.stats, full.buffer, full.hp), i, i)
    # the actor can diverge too (a huge actor learning rate)
    bad_a = HParams(HP.actor_lr.at[0].set(1e30), HP.critic_lr, HP.gamma, HP.tau, HP.batch_size)
    res_a = trainer(bad_a, KEYS)
    assert res_a["status"].tolist() == ["diverged", "ok", "ok"]


def test_bad_inputs_raise_clear_errors(trainer):
    with pytest.raises(ValueError, match="batch_size"):
        trainer.init(KEYS, HParams.create([1e-3] * 3, [1e-3] * 3, [0.9] * 3, [0.01] * 3,
                                          [33, 1, 1]))
    with pytest.raises(ValueError, match="key"):
        trainer.init(jax.random.split(jax.random.PRNGKey(0), 2), HP)
    env = ddpg_jax.vmap_env(BanditEnv())
    with pytest.raises(ValueError, match="max_episode_steps"):
        ddpg_jax.make_train(DDPGConfig(max_episode_steps=5), env, env.default_params())


HP5 = HParams.create([1e-3, 3e-4, 2e-3, 5e-4, 1e-4], [1e-3, 2e-3, 5e-4, 1e-3, 3e-3],
                     [0.9, 0.95, 0.8, 0.99, 0.7], [0.01, 0.05, 0.002, 0.1, 0.02],
                     [32, 8, 17, 1, 25])
KEYS5 = jax.random.split(jax.random.PRNGKey(5), 5)


@pytest.mark.parametrize("group,chunks", [(1, [(0, 1), (1, 2), (3, 4)]),
                                          (2, [(0, 2), (2, 4), (4, 5)])])
def test_lane_groups_make_whales_independent_of_the_population(group, chunks):
    """With lane groups of k, any sub-population starting at a multiple of k is bitwise the
    corresponding whales of the whole population (and k = 1: a whale == its single run)."""
    env = ddpg_jax.vmap_env(RandomLengthEnv(horizon=12, p_end=0.15))
    tr = ddpg_jax.make_train(CFG.replace(lane_group=group), env, env.default_params())
    full = tr.run(HP5, KEYS5)
    assert len(set(tr.results(full)["steps"].tolist())) > 1
    for lo, hi in chunks:
        part = tr.run(HP5.take(slice(lo, hi)), KEYS5[lo:hi])
        for j in range(hi - lo):
            assert _leaves_equal(part.learner, full.learner, j, lo + j), (lo, hi, j)
            assert _leaves_equal(part.stats, full.stats, j, lo + j), (lo, hi, j)


class EveryOtherInvalid:
    """A batched CountdownEnv (reward 1 per step) whose 1st, 3rd, ... episodes end invalid."""

    def __init__(self, horizon: int = 5, flag: bool = True):
        self.inner = ddpg_jax.vmap_env(CountdownEnv(horizon=horizon, terminal=False))
        self.flag = flag
        self.obs_dim, self.action_dim = self.inner.obs_dim, self.inner.action_dim

    def default_params(self):
        return self.inner.default_params()

    def reset(self, keys, params):
        obs, st = self.inner.reset(keys, params)
        return obs, (st, jnp.zeros(keys.shape[0], jnp.int32))

    def step(self, keys, state, actions, params):
        st, count = state
        obs, st, r, te, tr, info = self.inner.step(keys, st, actions, params)
        done = te | tr
        info = dict(info, invalid=done & (count % 2 == 0) & self.flag)
        return obs, (st, count + done), r, te, tr, info


@pytest.mark.parametrize("flag", [True, False])
def test_invalid_episodes_are_not_scored_and_are_driven_again(flag):
    cfg = DDPGConfig(actor_hidden=(8,), critic_hidden=(8, 8), buffer_capacity=64,
                     max_batch_size=8, warmup_steps=8, n_episodes=3, chunk_steps=64,
                     max_recorded_episodes=4)
    env = EveryOtherInvalid(flag=flag)
    tr = ddpg_jax.make_train(cfg, env, env.default_params())
    hp = HParams.reference(2, batch_size=[8, 8])
    state = tr.run(hp, jax.random.PRNGKey(0))
    res = tr.results(state)
    # 3 scored episodes of 5 steps each; with the flag, 3 more (invalid) were driven
    np.testing.assert_array_equal(res["fitness"], [15.0, 15.0])
    np.testing.assert_array_equal(res["episode_steps"][:, :3], 5)
    assert (res["episode_steps"][:, 3] == 0).all()
    assert (tr.progress(state)["steps"] == (30 if flag else 15)).all()
