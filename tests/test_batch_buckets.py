"""Batch buckets (issue 18): a whale's update runs at the smallest compiled minibatch that
holds its own batch, with the same samples and the same masked mean as the padded path."""

import jax
import numpy as np
import pytest

import ddpg_jax
from ddpg_jax import DDPGConfig, HParams, batch_ladder
from ddpg_jax.config import bucket_of
from ddpg_jax.probe_envs import RandomLengthEnv
from ddpg_jax.replay import buffer_add, buffer_init, buffer_sample

BASE = dict(actor_hidden=(16, 16), critic_hidden=(16, 16), buffer_capacity=256,
            max_batch_size=64, warmup_steps=64, n_episodes=None, total_steps=65,
            chunk_steps=65, lane_group=1)
HP = HParams.create([1e-3, 3e-4, 2e-3, 1e-3], [1e-3, 2e-3, 5e-4, 1e-3],
                    [0.9, 0.95, 0.8, 0.99], [0.01, 0.05, 0.002, 0.01], [20, 64, 5, 33])
KEYS = jax.random.split(jax.random.PRNGKey(7), 4)


def _trainer(buckets, **kw):
    env = ddpg_jax.vmap_env(RandomLengthEnv(horizon=30, p_end=0.05))
    return ddpg_jax.make_train(DDPGConfig(**{**BASE, **kw}, batch_buckets=buckets), env,
                               env.default_params())


def test_batch_ladder_and_bucket_index():
    assert batch_ladder(512, 32) == tuple(range(32, 513, 32))
    assert batch_ladder(100, 32) == (32, 64, 96, 100)
    b = (32, 64, 96, 100)
    got = np.asarray(bucket_of(b, np.array([1, 32, 33, 64, 65, 97, 100])))
    np.testing.assert_array_equal(got, [0, 0, 1, 1, 2, 3, 3])
    with pytest.raises(ValueError, match="step"):
        batch_ladder(64, 0)


@pytest.mark.parametrize("bad, match", [
    (dict(batch_buckets=(32, 48)), "ending at max_batch_size=64"),
    (dict(batch_buckets=(64, 32, 64)), "increasing"),
    (dict(batch_buckets=(32, 64), lane_group=None), "lane_group=1"),
    (dict(batch_buckets=(32, 64), lane_group=2), "lane_group=1"),
])
def test_config_rejects_bad_buckets(bad, match):
    with pytest.raises(ValueError, match=match):
        DDPGConfig(**{**BASE, **bad})


def test_sample_prefix_is_the_same_draws():
    buf = buffer_init(100, 3, 2)
    for i in range(100):
        buf = buffer_add(buf, np.full(3, i, np.float32), np.zeros(2, np.float32), float(i),
                         np.zeros(3, np.float32), np.bool_(False), np.bool_(True))
    k = jax.random.PRNGKey(3)
    full, part = buffer_sample(k, buf, 64), buffer_sample(k, buf, 64, n=16)
    np.testing.assert_array_equal(part.reward, full.reward[:16])
    assert len(set(np.asarray(full.reward).tolist())) > 10  # really random draws


def test_first_update_matches_the_padded_path():
    # learning starts once 64 transitions are stored: one update per whale at step 64
    pad = _trainer(None, total_steps=64, chunk_steps=64)
    buck = _trainer((16, 32, 48, 64), total_steps=64, chunk_steps=64)
    a, b = pad.run(HP, KEYS), buck.run(HP, KEYS)
    assert np.all(np.asarray(b.stats.n_updates) == 1)
    for x, y in zip(jax.tree_util.tree_leaves(a.learner), jax.tree_util.tree_leaves(b.learner),
                    strict=True):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=2e-5, atol=2e-7)
    moved = jax.tree_util.tree_leaves(jax.tree_util.tree_map(
        lambda n, o: np.abs(np.asarray(n) - np.asarray(o)).max(), b.learner.actor,
        buck.init(KEYS, HP).learner.actor))
    assert max(moved) > 0  # the update did something


def test_whale_is_independent_of_its_population_and_no_retrace():
    tr = _trainer((16, 32, 48, 64), total_steps=150, chunk_steps=50)
    whole = tr.run(HP, KEYS)
    sub = tr.run(HP.take(slice(2, 4)), KEYS[2:4])  # other batch sizes, other N
    for x, y in zip(jax.tree_util.tree_leaves(whole.learner),
                    jax.tree_util.tree_leaves(sub.learner), strict=True):
        np.testing.assert_array_equal(np.asarray(x)[2:4], np.asarray(y))
    traces = dict(tr.trace_count)
    tr.run(HP.replace(batch_size=np.array([64, 5, 33, 20], np.int32)), KEYS)
    assert tr.trace_count == traces  # new batch sizes are data: no re-trace
