"""A small preset's DDPG population learns to drive the JAX car (sim_track) on Aalborg."""

import jax
import numpy as np
import pytest

import ddpg_jax
from ddpg_jax import OU_TORCS, DDPGConfig, HParams
from ddpg_jax.evaluate import evaluate

sim_env = pytest.importorskip("sim_track.env")

SEED = 0


@pytest.mark.slow
def test_small_preset_learns_to_drive_on_the_jax_car():
    """Seed 0; Aalborg with random starts, 1000-step episodes; 4 whales (actor 64-64, critic
    128-128, OU noise of the TORCS DDPG code), 60k steps each (about 3 minutes on a quiet
    2-core machine, 8 under load). Untrained, the car does not move (0 m, no-progress
    termination); after training the best greedy whale drives well over 100 m per episode
    and at least two whales clearly exceed 50 m."""
    env1 = sim_env.SimTrackEnv()
    env = ddpg_jax.vmap_env(env1)
    params = env1.default_params(track="aalborg", max_steps=1000, random_start=True)
    cfg = DDPGConfig(actor_hidden=(64, 64), critic_hidden=(128, 128), buffer_capacity=50_000,
                     max_batch_size=64, warmup_steps=1000, n_episodes=None,
                     total_steps=60_000, max_recorded_episodes=2000, chunk_steps=10_000,
                     max_episode_steps=1000, **OU_TORCS)
    tr = ddpg_jax.make_train(cfg, env, params)
    hp = HParams.create([3e-4, 1e-4, 1e-3, 1e-4], [3e-3, 1e-3, 1e-3, 3e-3],
                        [0.95, 0.99, 0.9, 0.97], [5e-3, 1e-3, 1e-2, 5e-3], [64, 32, 64, 64])
    k_train, k_eval = jax.random.split(jax.random.PRNGKey(SEED))
    st = tr.init(k_train, hp)
    before = evaluate(k_eval, env, params, st.learner.actor, cfg, n_episodes=3)
    while not tr.is_done(st):
        st = tr.run_chunk(st)
    after = evaluate(k_eval, env, params, st.learner.actor, cfg, n_episodes=3)
    d0 = before["episode_distance"].mean(1)
    d1 = after["episode_distance"].mean(1)
    assert (d0 < 5.0).all(), before["episode_distance"]
    assert d1.max() > 100.0, after["episode_distance"]
    assert (d1 > 50.0).sum() >= 2, after["episode_distance"]
    res = tr.results(st)
    assert (res["status"] == "ok").all() and np.isfinite(res["fitness"]).all()
    best = int(np.argmax(d1))
    dist = res["episode_distance"][best][res["episode_mask"][best]]
    assert dist[-20:].mean() > dist[:20].mean() + 20.0  # the training curve (Fig. 4) rises
