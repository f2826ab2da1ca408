"""A small population learns to drive the JAX car (sim_track) on Aalborg with the annealed
exploration of the DDPG-on-TORCS reference code (issue 16)."""

import jax
import numpy as np
import pytest

import ddpg_jax
from ddpg_jax import OU_TORCS, DDPGConfig, HParams
from ddpg_jax.evaluate import evaluate

sim_env = pytest.importorskip("sim_track.env")

SEED = 0


@pytest.mark.slow
def test_small_population_learns_to_drive_greedily_on_the_jax_car():
    """Seed 0; Aalborg from the start line, 2,000-step episodes, the paper's rules; 3 whales
    (64-64 nets) with the paper's optimum and two nearby sets, annealed noise reaching the
    greedy policy at 40k of 50k steps (a few minutes on a quiet 2-core machine). Untrained,
    the greedy car does not move (accel and brake near 0.5: braking wins); after training the
    behaviour policy is the greedy one (eps 0) and the best greedy whale drives the whole
    first straight, past 150 m, up to the first corner or beyond."""
    env1 = sim_env.SimTrackEnv()
    env = ddpg_jax.vmap_env(env1)
    params = env1.default_params(track="aalborg", max_steps=2000)
    cfg = DDPGConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), buffer_capacity=50_000,
                     max_batch_size=64, warmup_steps=1000, n_episodes=None,
                     total_steps=50_000, max_recorded_episodes=2000, chunk_steps=10_000,
                     max_episode_steps=2000, noise="annealed", explore_steps=40_000,
                     **OU_TORCS)
    tr = ddpg_jax.make_train(cfg, env, params)
    hp = HParams.create([7e-4, 5e-4, 1e-3], [4.6e-3, 3e-3, 5e-3], [0.96, 0.97, 0.95],
                        [6.7e-3, 5e-3, 1e-2], [50, 64, 50])
    k_train, k_eval = jax.random.split(jax.random.PRNGKey(SEED))
    st = tr.init(k_train, hp)
    before = evaluate(k_eval, env, params, st.learner.actor, cfg, n_episodes=1)
    while not tr.is_done(st):
        st = tr.run_chunk(st)
    assert (tr.explore_eps(st) == 0.0).all()
    after = evaluate(k_eval, env, params, st.learner.actor, cfg, n_episodes=1,
                     explore_eps=tr.explore_eps(st))
    d0 = before["episode_distance"][:, 0]
    d1 = after["episode_distance"][:, 0]
    assert (d0 < 5.0).all(), d0
    assert d1.max() > 150.0, d1
    res = tr.results(st)
    assert (res["status"] == "ok").all() and np.isfinite(res["fitness"]).all()
    best = int(np.argmax(d1))
    dist = res["episode_distance"][best][res["episode_mask"][best]]
    assert dist[-20:].mean() > dist[:20].mean() + 20.0  # the training curve (Fig. 4) rises
