"""Learning works: probe critics converge to the known Q, the bandit actor to the optimum."""

import jax
import numpy as np

import ddpg_jax
from ddpg_jax import DDPGConfig, HParams
from ddpg_jax.evaluate import evaluate
from ddpg_jax.networks import critic_apply
from ddpg_jax.probe_envs import BanditEnv, CountdownEnv

SMALL = dict(actor_hidden=(32, 32), critic_hidden=(64, 64), buffer_capacity=2000,
             max_batch_size=64, n_episodes=None, max_recorded_episodes=1000, chunk_steps=1000)


def test_critic_converges_to_known_q_terminated_and_truncated():
    """Countdown: Q(t) = (1 - g^(H-t))/(1 - g) if the episode terminates, 1/(1 - g) if it is
    truncated (bootstraps); both modes in one env (mode in obs[1])."""
    env1 = CountdownEnv(horizon=5, terminal=None)
    env = ddpg_jax.vmap_env(env1)
    cfg = DDPGConfig(**SMALL, warmup_steps=64, total_steps=4000)
    tr = ddpg_jax.make_train(cfg, env, env.default_params())
    gamma = 0.75
    hp = HParams.create([1e-4] * 2, [2e-3] * 2, [gamma] * 2, [0.02] * 2, [64, 32])
    st = tr.run(hp, jax.random.PRNGKey(0))
    t = np.arange(5)
    for mode in (1.0, 0.0):
        obs = np.zeros((5, 29), np.float32)
        obs[:, 0], obs[:, 1] = t / 5, mode
        act = np.tile(np.array([0.0, 0.5, 0.5], np.float32), (5, 1))
        want = env1.q_star(t, gamma, terminal=bool(mode))
        for i in range(2):
            critic = jax.tree_util.tree_map(lambda x: x[i], st.learner.critic)  # noqa: B023
            q = np.asarray(jax.jit(critic_apply)(critic, obs, act))
            np.testing.assert_allclose(q, want, rtol=0.08, err_msg=f"whale {i} mode {mode}")
    # the two modes really differ (4.0 vs 1.0 at the last step): a no-bootstrap bug fails
    assert env1.q_star(4, gamma, False) - env1.q_star(4, gamma, True) > 2.5


def test_bandit_actor_learns_the_optimal_action():
    """Bandit: Q*(s, a) = r(s, a); the greedy actor should approach a* = (s0, 0.7, 0)."""
    env1 = BanditEnv(obs_dim=29)
    env = ddpg_jax.vmap_env(env1)
    cfg = DDPGConfig(**dict(SMALL, max_recorded_episodes=3000), warmup_steps=100,
                     total_steps=3000)
    tr = ddpg_jax.make_train(cfg, env, env.default_params())
    hp = HParams.create([3e-4] * 2, [1e-3, 3e-3], [0.0] * 2, [0.01] * 2, [64, 32])
    key = jax.random.PRNGKey(1)
    k_train, k_eval = jax.random.split(key)
    st0 = tr.init(k_train, hp)
    st = tr.run(hp, k_train)
    params = env.default_params()
    before = evaluate(k_eval, env, params, st0.learner.actor, cfg, n_episodes=200)
    after = evaluate(k_eval, env, params, st.learner.actor, cfg, n_episodes=200)
    r0, r1 = before["episode_reward"].mean(1), after["episode_reward"].mean(1)
    assert (r0 < 0.6).all(), r0   # untrained: about 1 - 1/3 - 0.04 - 0.25 = 0.38
    assert (r1 > 0.85).all(), r1  # the optimum is 1
    res = tr.results(st)
    late, early = res["episode_reward"][:, -300:].mean(1), res["episode_reward"][:, :300].mean(1)
    assert (late > early + 0.2).all()
