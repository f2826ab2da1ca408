"""Greedy evaluation and agent save/load."""

import jax
import numpy as np
import pytest

import ddpg_jax
from ddpg_jax import DDPGConfig, HParams
from ddpg_jax import checkpoint as ck
from ddpg_jax.evaluate import evaluate
from ddpg_jax.networks import init_actor
from ddpg_jax.probe_envs import BanditEnv, RandomLengthEnv

CFG = DDPGConfig(actor_hidden=(16, 16), critic_hidden=(16, 16), buffer_capacity=128,
                 max_batch_size=16, warmup_steps=8, n_episodes=20, chunk_steps=100)


def test_evaluate_counts_episodes_steps_distance():
    env1 = RandomLengthEnv(horizon=9, p_end=0.3)
    env = ddpg_jax.vmap_env(env1)
    actor = jax.vmap(lambda k: init_actor(k, 29, CFG))(jax.random.split(jax.random.PRNGKey(0), 3))
    out = evaluate(jax.random.PRNGKey(1), env, env.default_params(), actor, CFG, 7)
    assert out["episode_reward"].shape == (3, 7) and out["episode_mask"].all()
    # reward 1 and 1 m per step: reward == steps == distance, mean reward per step 1
    np.testing.assert_array_equal(out["episode_reward"], out["episode_steps"])
    np.testing.assert_array_equal(out["episode_distance"], out["episode_steps"])
    np.testing.assert_allclose(out["mean_reward_per_step"], 1.0)
    assert (out["episode_steps"] >= 1).all() and (out["episode_steps"] <= 9).all()
    assert len(np.unique(out["episode_steps"])) > 2
    capped = evaluate(jax.random.PRNGKey(1), env, env.default_params(), actor, CFG, 7,
                      max_total_steps=5)
    assert (capped["episodes"] < 7).all()
    assert np.isnan(capped["mean_reward_per_step"][~capped["episode_mask"]]).all()
    with pytest.raises(ValueError, match="n_episodes"):
        evaluate(jax.random.PRNGKey(1), env, env.default_params(), actor, CFG, 0)


def test_saved_agent_evaluates_identically(tmp_path):
    env = ddpg_jax.vmap_env(BanditEnv(obs_dim=29))
    cfg = CFG.replace(n_episodes=60)
    tr = ddpg_jax.make_train(cfg, env, env.default_params())
    hp = HParams.create([1e-3, 1e-4], [1e-3, 3e-3], [0.9, 0.0], [0.01, 0.1], [16, 5])
    st = tr.run(hp, jax.random.PRNGKey(3))
    agent = ck.agent_from_state(st, cfg)
    ck.save_agent(tmp_path / "agent.msgpack", agent)
    loaded = ck.load_agent(tmp_path / "agent.msgpack")
    assert loaded.config == cfg
    np.testing.assert_array_equal(loaded.hp.batch_size, [16, 5])
    np.testing.assert_allclose(loaded.hp.actor_lr, [1e-3, 1e-4])
    params = env.default_params()
    e1 = evaluate(jax.random.PRNGKey(5), env, params, agent.actor, cfg, 15)
    e2 = evaluate(jax.random.PRNGKey(5), env, params, loaded.actor, loaded.config, 15)
    for k in ("episode_reward", "episode_steps", "episode_distance"):
        np.testing.assert_array_equal(e1[k], e2[k])
    one = loaded.take(1)
    e3 = evaluate(jax.random.split(jax.random.PRNGKey(5), 2)[1:], env, params, one.actor,
                  cfg, 15)
    np.testing.assert_allclose(e3["episode_reward"][0], e1["episode_reward"][1], rtol=1e-5)
    assert loaded.env == () and loaded.env_options() == {}  # none given: none recorded
    (tmp_path / "bad.msgpack").write_bytes(ck.state_to_bytes(st))
    with pytest.raises(ValueError, match="agent"):
        ck.load_agent(tmp_path / "bad.msgpack")
    # the env options of the training travel with the agents
    ck.save_agent(tmp_path / "env.msgpack",
                  ck.agent_from_state(st, cfg, env={"rules": "reference",
                                                    "gear_down_margin_kmh": 3.0}))
    env = ck.load_agent(tmp_path / "env.msgpack")
    assert env.env_options() == {"rules": "reference", "gear_down_margin_kmh": 3.0}
    assert env.take(0).env == env.env
