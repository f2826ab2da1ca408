"""Exploration schedules (ddpg_jax.noise): eps, the reference code's form, greedy at eps 0."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import OU_TORCS, DDPGConfig, noise
from ddpg_jax.networks import actor_apply, init_actor
from ddpg_jax.noise import annealed_noise, behaviour_mean, explore_scale
from ddpg_jax.train import explore_action

SMALL = dict(actor_hidden=(16, 16), critic_hidden=(16, 16), n_episodes=1)
ANNEALED = DDPGConfig(**SMALL, **OU_TORCS, noise="annealed", explore_steps=1_000)


def test_eps_is_one_at_zero_half_in_the_middle_and_zero_from_the_end():
    eps = [float(explore_scale(s, ANNEALED)) for s in (0, 500, 1_000, 5_000)]
    assert eps == [1.0, 0.5, 0.0, 0.0]
    assert float(explore_scale(10**6, ANNEALED.replace(explore_steps=None))) == 1.0


def test_annealed_noise_is_eps_theta_mu_minus_a_plus_sigma_n():
    a = jnp.array([0.3, 0.9, 0.7])
    key = jax.random.PRNGKey(3)
    for eps in (1.0, 0.25):
        got = annealed_noise(key, a, jnp.float32(eps), ANNEALED)
        n = jax.random.normal(jax.random.split(key)[0], (3,))
        want = eps * (np.array(OU_TORCS["ou_theta"]) * (np.array(OU_TORCS["ou_mu"]) - a)
                      + np.array(OU_TORCS["ou_sigma"]) * n)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
    # theta = 1 on accel and brake: at eps = 1 the actor's accel/brake are replaced by mu + sN
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    acts = jax.vmap(lambda k: a + annealed_noise(k, a, jnp.float32(1.0), ANNEALED))(keys)
    np.testing.assert_allclose(np.asarray(acts[:, 1:]).mean(0), [0.5, -0.1], atol=0.01)
    np.testing.assert_allclose(np.asarray(acts[:, 1:]).std(0), [0.1, 0.05], rtol=0.05)


@pytest.mark.parametrize("noise", ["ou", "annealed", "none"])
def test_behaviour_is_the_greedy_actor_at_eps_zero(noise):
    cfg = DDPGConfig(**SMALL, **OU_TORCS, noise=noise, explore_steps=100)
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg.replace(final_init=0.5))
    obs = jax.random.normal(jax.random.PRNGKey(2), (29,))
    greedy = actor_apply(actor, obs, cfg)
    for k in range(5):
        a, _ = explore_action(actor, obs, jnp.asarray(cfg.ou_mu), jax.random.PRNGKey(k), cfg,
                              steps=100)
        np.testing.assert_array_equal(a, jnp.clip(greedy, 0.0 * greedy - 1.0, 1.0)
                                      .at[1:].set(jnp.clip(greedy[1:], 0.0, 1.0)))
        np.testing.assert_array_equal(behaviour_mean(greedy, jnp.float32(0.0), cfg), greedy)
    # and it is not greedy before the end of the schedule
    a, _ = explore_action(actor, obs, jnp.asarray(cfg.ou_mu), jax.random.PRNGKey(0), cfg,
                          steps=50)
    assert noise == "none" or not np.allclose(a, greedy)


def test_stochastic_brake_rate_and_its_values():
    cfg = ANNEALED.replace(stochastic_brake=0.1)
    a = jnp.array([0.0, 0.5, 0.0])
    keys = jax.random.split(jax.random.PRNGKey(7), 20_000)
    brake = np.asarray(jax.vmap(lambda k: annealed_noise(k, a, jnp.float32(1.0), cfg))(keys))[:, 2]
    # theta 1 at eps 1: brake = mu + sigma N; mu = -0.1 (sigma 0.05) or 0.2 (sigma 0.1)
    # P(brake > 0.05) = 0.1 P(N(0.2, 0.1) > 0.05) + 0.9 P(N(-0.1, 0.05) > 0.05) = 0.0945
    assert abs((brake > 0.05).mean() - 0.0945) < 0.008, (brake > 0.05).mean()
    assert abs(brake.mean() - (0.1 * 0.2 + 0.9 * -0.1)) < 0.003, brake.mean()
    off = np.asarray(jax.vmap(lambda k: annealed_noise(k, a, jnp.float32(1.0), ANNEALED))(keys))
    assert (off[:, 2] > 0.05).mean() < 0.004  # 0.00135 expected


def test_correlated_noise_holds_a_pedal_deviation_and_stays_greedy_at_eps_zero():
    cfg = ANNEALED.replace(noise_corr_steps=(0.0, 25.0, 25.0))
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg.replace(final_init=0.5))
    obs = jax.random.normal(jax.random.PRNGKey(2), (29,))

    def run(steps):
        def body(z, k):
            a, z = explore_action(actor, obs, z, k, cfg, steps)
            return z, (a, z)
        return jax.lax.scan(body, noise.ou_reset(cfg), jax.random.split(jax.random.key(0),
                                                                          20_000))[1]

    acts, z = (np.asarray(v) for v in jax.jit(run)(0))
    assert np.all(z[0] != 0.0) and np.abs(z[0]).max() < 1.0  # starts from 0 at a reset
    z = z[500:]
    np.testing.assert_allclose(z.std(0), 1.0, atol=0.08)  # unit variance, every dimension
    lag1 = [np.corrcoef(z[:-1, i], z[1:, i])[0, 1] for i in range(3)]
    assert abs(lag1[0]) < 0.03  # T = 0: white, the reference code's
    np.testing.assert_allclose(lag1[1:], np.exp(-1 / 25), atol=0.01)
    # at eps 1 the accel is mu + sigma z (theta 1): 0.5 + 0.1 z, held for ~25 steps
    np.testing.assert_allclose(acts[500:, 1], np.clip(0.5 + 0.1 * z[:, 1], 0, 1), atol=1e-5)
    greedy = np.asarray(actor_apply(actor, obs, cfg))
    at_end = np.asarray(jax.jit(run)(cfg.explore_steps)[0])
    np.testing.assert_allclose(at_end, np.broadcast_to(np.clip(greedy, [-1, 0, 0], 1),
                                                       at_end.shape), atol=1e-6)
    # without it the annealed form is what it was (white N)
    np.testing.assert_allclose(noise.ou_reset(ANNEALED), OU_TORCS["ou_mu"])


def test_uniform_warmup_actions_cover_the_box_then_stop():
    cfg = ANNEALED.replace(warmup_actions="uniform")
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg)
    obs = jnp.zeros(29)
    keys = jax.random.split(jax.random.PRNGKey(0), 2000)
    warm = jax.vmap(lambda k: explore_action(actor, obs, jnp.zeros(3), k, cfg, 0, True)[0])(keys)
    w = np.asarray(warm)
    assert w[:, 0].min() < -0.95 and w[:, 0].max() > 0.95 and abs(w[:, 0].mean()) < 0.05
    assert w[:, 2].min() < 0.05 and w[:, 2].max() > 0.95
    after = jax.vmap(lambda k: explore_action(actor, obs, jnp.zeros(3), k, cfg, 0, False)[0])(
        keys)
    assert np.asarray(after)[:, 2].max() < 0.3  # the annealed brake around -0.1, clipped


def test_bad_noise_options_name_the_field():
    with pytest.raises(ValueError, match="noise"):
        DDPGConfig(**SMALL, noise="gauss")
    with pytest.raises(ValueError, match="stochastic_brake"):
        DDPGConfig(**SMALL, noise="ou", stochastic_brake=0.1)
    with pytest.raises(ValueError, match="explore_steps"):
        DDPGConfig(**SMALL, explore_steps=0)
    with pytest.raises(ValueError, match="final_init"):
        DDPGConfig(**SMALL, final_init="big")
    with pytest.raises(ValueError, match="noise_corr_steps.*3 correlation times"):
        ANNEALED.replace(noise_corr_steps=(25.0, 25.0))
    with pytest.raises(ValueError, match="noise_corr_steps.*noise='annealed'"):
        DDPGConfig(**SMALL, noise="ou", noise_corr_steps=(0.0, 25.0, 25.0))
    with pytest.raises(ValueError, match="noise_corr_steps.*brake bursts"):
        ANNEALED.replace(noise_corr_steps=(0.0, 25.0, 25.0), brake_burst_rate=0.01)
