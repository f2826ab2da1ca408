"""The pipeline validates the policy its training converged to (issue 16), on a probe env.

BanditEnv's reward 1 - (steer - s0)^2 - (accel - c)^2 - brake^2 reveals the action, so the
validation's first episode reward says which policy ran.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import HParams
from ddpg_jax.env_api import vmap_env
from ddpg_jax.networks import actor_apply
from ddpg_jax.probe_envs import BanditEnv
from ddpg_jax.train import whale_keys
from woa_jax import experiment
from woa_jax.experiment import config as C

ENV = BanditEnv()


def factory(track, max_steps, n, purpose, **kw):
    return vmap_env(ENV), ENV.default_params()


@pytest.mark.parametrize("noise, explore_steps, eps_end", [("annealed", 20, 0.0),
                                                           ("torcs", 0, 1.0)])
def test_validation_runs_the_converged_behaviour_policy(noise, explore_steps, eps_end):
    cfg = C.resolve("smoke", dict(noise=noise, explore_steps=explore_steps, episodes=40,
                                  max_steps=1, warmup_steps=8, chunk_steps=10, val_episodes=2,
                                  val_max_steps=1, actor_hidden=(8,), critic_hidden=(8, 8),
                                  buffer_size=512, final_init="0.5", progress=False))
    eng = experiment.Engine(cfg, env_factory=factory)
    tr = eng.trainer(2, 64)
    st = tr.run(HParams.reference(2), jax.random.key(0))
    np.testing.assert_array_equal(tr.explore_eps(st), [eps_end, eps_end])
    key = jax.random.key(1)
    val = eng.evaluate(key, tr, st)
    # episode 0 of agent i: the obs drawn by the evaluation's reset, the behaviour's mean
    mu = np.array(tr.config.ou_mu) if noise == "torcs" else np.zeros(3)
    for i, k in enumerate(whale_keys(key, 2)):
        obs0, _ = ENV.reset(jax.random.split(k)[0], None)
        actor = jax.tree.map(lambda x, i=i: x[i], st.learner.actor)
        a = jnp.clip(actor_apply(actor, obs0, tr.config) + eps_end * mu,
                     jnp.array([-1.0, 0, 0]), 1.0)
        np.testing.assert_allclose(val["episode_reward"][i, 0], ENV.reward(obs0, a), rtol=1e-5)
        greedy = ENV.reward(obs0, actor_apply(actor, obs0, tr.config))
        if noise == "torcs":  # the old validation (the bare actor) would differ
            assert abs(float(greedy) - float(val["episode_reward"][i, 0])) > 1e-3


def test_drive_runs_one_episode_on_the_training_track():
    calls = []

    def recording(track, max_steps, n, purpose, **kw):
        calls.append((track, purpose, kw))
        return factory(track, max_steps, n, purpose)

    cfg = C.resolve("smoke", dict(episodes=4, max_steps=1, warmup_steps=2, chunk_steps=2,
                                  val_episodes=3, val_max_steps=1, actor_hidden=(8,),
                                  critic_hidden=(8, 8), buffer_size=512, progress=False,
                                  random_start=True, val_random_start=True))
    eng = experiment.Engine(cfg, env_factory=recording)
    tr = eng.trainer(2, 64)
    st = tr.run(HParams.reference(2), jax.random.key(0))
    calls.clear()
    drive = eng.evaluate(jax.random.key(1), tr, st, purpose="drive")
    val = eng.evaluate(jax.random.key(1), tr, st)
    assert calls == [(cfg.train_track, "drive", {}),
                     (cfg.val_track, "validate", {"random_start": True})]
    assert drive["episode_reward"].shape == (2, 1) and val["episode_reward"].shape == (2, 3)
