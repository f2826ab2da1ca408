"""n-step TD targets (DDPGConfig.n_step): the replay's sums, their boundaries, and learning."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import DDPGConfig, HParams, make_train, vmap_env
from ddpg_jax.losses import critic_values, td_target
from ddpg_jax.networks import actor_apply, init_actor, init_critic
from ddpg_jax.probe_envs import CountdownEnv
from ddpg_jax.replay import buffer_add, buffer_init, buffer_sample, buffer_sample_nstep


def _buffer(rewards, ends, terms, cap):
    """Transitions with obs = next_obs = their index; rewards, episode ends, terminations."""
    buf = buffer_init(cap, 1, 1)
    for i, (r, e, t) in enumerate(zip(rewards, ends, terms, strict=True)):
        buf = buffer_add(buf, jnp.full(1, i, jnp.float32), jnp.zeros(1), jnp.float32(r),
                         jnp.full(1, i, jnp.float32), jnp.bool_(t), jnp.bool_(True),
                         jnp.bool_(e))
    return buf


def _by_index(batch):
    """{drawn transition index: (summed reward, last index, terminated, discount)}."""
    return {int(o): (float(r), int(n), float(t), float(d)) for o, r, n, t, d in zip(
        batch.obs[:, 0], batch.reward, batch.next_obs[:, 0], batch.terminated,
        batch.discount, strict=True)}


def test_nstep_sums_stop_at_episode_ends_and_at_the_newest_transition():
    # episode A: 0, 1, 2 (terminated at 2); episode B: 3, 4 (truncated at 4); C: 5, 6 (open)
    rewards = [1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0]
    ends = [0, 0, 1, 0, 1, 0, 0]
    terms = [0, 0, 1, 0, 0, 0, 0]
    buf = _buffer(rewards, ends, terms, cap=16)
    g = 0.5
    got = _by_index(buffer_sample_nstep(jax.random.PRNGKey(0), buf, 512, 3, jnp.float32(g)))
    assert set(got) == set(range(7))
    want = {0: (1 + g * 2 + g * g * 4, 2, 1.0, g**3), 1: (2 + g * 4, 2, 1.0, g**2),
            2: (4.0, 2, 1.0, g), 3: (8 + g * 16, 4, 0.0, g**2), 4: (16.0, 4, 0.0, g),
            5: (32 + g * 64, 6, 0.0, g**2), 6: (64.0, 6, 0.0, g)}
    for i, w in want.items():
        np.testing.assert_allclose(got[i], w, rtol=1e-6, err_msg=f"transition {i}")
    one = buffer_sample(jax.random.PRNGKey(0), buf, 512)
    same = buffer_sample_nstep(jax.random.PRNGKey(0), buf, 512, 1, jnp.float32(g))
    for f in ("obs", "action", "reward", "next_obs", "terminated"):
        np.testing.assert_array_equal(getattr(one, f), getattr(same, f))
    np.testing.assert_allclose(same.discount, g)


def test_nstep_sums_do_not_wrap_past_the_write_head_of_a_full_ring():
    buf = _buffer([float(i) for i in range(7)], [0] * 7, [0] * 7, cap=4)  # holds 3,4,5,6
    assert int(buf.ptr) == 3  # the next write overwrites 3; 6 is the newest
    got = _by_index(buffer_sample_nstep(jax.random.PRNGKey(1), buf, 256, 3, jnp.float32(1.0)))
    assert got[6] == (6.0, 6, 0.0, 1.0)  # not 6 + 3 (the oldest, slot 3 after slot 2)
    assert got[5] == (11.0, 6, 0.0, 1.0) and got[3] == (12.0, 5, 0.0, 1.0)


def test_td_target_bootstraps_with_the_batch_discount():
    cfg = DDPGConfig(actor_hidden=(8,), critic_hidden=(8, 8), n_episodes=1, n_step=3)
    buf = _buffer([1.0, 1.0, 1.0, 1.0], [0, 0, 0, 0], [0, 0, 0, 0], cap=8)
    batch = buffer_sample_nstep(jax.random.PRNGKey(2), buf, 64, 3, jnp.float32(0.9))
    batch = batch.replace(obs=jnp.zeros((64, 29)), next_obs=jnp.ones((64, 29)))
    actor = init_actor(jax.random.PRNGKey(3), 29, cfg)
    critic = init_critic(jax.random.PRNGKey(4), 29, cfg)
    q = critic_values(critic, batch.next_obs, actor_apply(actor, batch.next_obs, cfg), cfg)[0]
    y = td_target(actor, critic, batch, jnp.float32(0.9), cfg)
    np.testing.assert_allclose(y, batch.reward + batch.discount * q, rtol=1e-6)
    assert len(set(np.round(np.asarray(batch.discount), 6).tolist())) > 1


def test_nstep_critic_converges_to_the_known_q():
    """Countdown (terminating, H = 5; rewards do not depend on the action): 3-step targets
    learn the same Q*(t) as one-step ones."""
    env1 = CountdownEnv(horizon=5, terminal=True)
    cfg = DDPGConfig(actor_hidden=(32, 32), critic_hidden=(64, 64), buffer_capacity=2000,
                     max_batch_size=64, n_episodes=None, total_steps=3000, warmup_steps=64,
                     n_step=3)
    hp = HParams.create([1e-4] * 2, [2e-3] * 2, [0.75] * 2, [0.02] * 2, [64, 32])
    st = make_train(cfg, vmap_env(env1), vmap_env(env1).default_params()).run(
        hp, jax.random.PRNGKey(0))
    t = np.arange(5)
    obs = np.zeros((5, 29), np.float32)
    obs[:, 0] = t / 5
    act = np.tile(np.array([0.0, 0.5, 0.5], np.float32), (5, 1))
    for i in range(2):
        crit = jax.tree_util.tree_map(lambda x: x[i], st.learner.critic)  # noqa: B023
        np.testing.assert_allclose(critic_values(crit, obs, act, cfg)[0],
                                   env1.q_star(t, 0.75, True), rtol=0.08, err_msg=f"whale {i}")


@pytest.mark.parametrize("bad", [0, 2.5, True])
def test_bad_n_step_names_the_field(bad):
    with pytest.raises(ValueError, match="n_step"):
        DDPGConfig(n_episodes=1, n_step=bad)
