"""Learning remedies (named options, off by default): brake bursts, the pre-activation
penalty on the actor's squashed heads and TD3's target policy smoothing."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import OU_TORCS, DDPGConfig, HParams, make_train, vmap_env
from ddpg_jax.learner import ddpg_update, learner_init
from ddpg_jax.losses import (
    actor_loss,
    batch_mask,
    critic_loss,
    critic_values,
    target_action,
    td_target,
)
from ddpg_jax.networks import actor_apply, actor_output, actor_preact, init_actor, init_critic
from ddpg_jax.noise import ou_reset
from ddpg_jax.probe_envs import CountdownEnv
from ddpg_jax.replay import Batch
from ddpg_jax.train import explore_action

SMALL = dict(actor_hidden=(16, 16), critic_hidden=(16, 16), n_episodes=1)
BURSTS = DDPGConfig(**SMALL, **OU_TORCS, noise="annealed", explore_steps=10_000,
                    brake_burst_rate=0.02, brake_burst_steps=10)


def _brakes(cfg: DDPGConfig, steps: int, n: int = 6_000) -> np.ndarray:
    """The behaviour's brake over n consecutive env steps at a fixed schedule position."""
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg)
    # an actor that never brakes (as trained actors end up), so a brake > 0 is exploration
    actor = {**actor, "out": {**actor["out"], "b": actor["out"]["b"].at[2].set(-20.0)}}
    obs = jnp.zeros(29)

    def body(state, k):
        a, state = explore_action(actor, obs, state, k, cfg, steps)
        return state, a[2]

    _, b = jax.lax.scan(body, ou_reset(cfg), jax.random.split(jax.random.PRNGKey(5), n))
    return np.asarray(b)


def _runs(on: np.ndarray) -> list[int]:
    """Lengths of the runs of True."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(int), [0]])))
    return list(edges[1::2] - edges[::2])


def test_bursts_last_their_length_start_at_their_rate_and_brake_around_mu():
    b = _brakes(BURSTS, 0)
    on = b > 0.1  # outside bursts the brake is -0.1 + 0.05 N, clipped: > 0.1 has P 3e-5
    runs = _runs(on)
    # a burst is 10 steps at N(0.5, 0.2) clipped: nearly always > 0.1 throughout
    assert np.median(runs) == 10 and max(runs) <= 20, runs[:20]
    # a new burst starts with P 0.02 per step outside one: share 0.2 / 1.2 of the steps
    assert abs(on.mean() - 0.2 / 1.2) < 0.03, on.mean()
    assert abs(b[on].mean() - 0.5) < 0.03, b[on].mean()
    assert (_brakes(BURSTS.replace(brake_burst_rate=0.0), 0) > 0.1).mean() < 0.002


def test_bursts_anneal_with_eps_and_stop_at_eps_zero():
    half = (_brakes(BURSTS, 5_000) > 0.1).mean()  # eps 0.5: rate 0.01, brake eps-scaled
    assert 0.03 < half < 0.12, half
    greedy = _brakes(BURSTS.replace(brake_burst_rate=0.0, noise="none"), 10_000)
    np.testing.assert_array_equal(_brakes(BURSTS, 10_000), greedy)


def test_preact_penalty_adds_the_mean_square_of_squashed_pre_activations():
    cfg = DDPGConfig(**SMALL, final_init=2.0)
    actor = init_actor(jax.random.PRNGKey(0), 29, cfg)
    critic = init_critic(jax.random.PRNGKey(1), 29, cfg)
    obs = jax.random.normal(jax.random.PRNGKey(2), (8, 29))
    batch = Batch(obs, jnp.zeros((8, 3)), jnp.zeros(8), obs, jnp.zeros(8))
    w = batch_mask(8, jnp.int32(6))
    base = actor_loss(actor, critic, batch, w, cfg)
    c = 0.3
    got = actor_loss(actor, critic, batch, w, cfg.replace(actor_preact_penalty=c))
    z = np.asarray(actor_preact(actor, obs, cfg))[:6]
    np.testing.assert_allclose(got - base, c * np.mean(np.mean(z * z, axis=1)), rtol=1e-5)
    # a saturated brake head: the penalty's gradient pulls its bias back towards 0
    sat = {**actor, "out": {**actor["out"], "b": actor["out"]["b"].at[2].set(-12.0)}}
    g0 = jax.grad(actor_loss)(sat, critic, batch, w, cfg)["out"]["b"][2]
    g1 = jax.grad(actor_loss)(sat, critic, batch, w, cfg.replace(actor_preact_penalty=c))
    assert abs(float(g0)) < 1e-3 and float(g1["out"]["b"][2]) < -1.0


def test_bad_remedy_options_name_the_field():
    with pytest.raises(ValueError, match="brake_burst_rate"):
        DDPGConfig(**SMALL, noise="ou", brake_burst_rate=0.01)
    with pytest.raises(ValueError, match="brake_burst_rate"):
        DDPGConfig(**SMALL, noise="annealed", brake_burst_rate=1.5)
    with pytest.raises(ValueError, match="brake_burst_steps"):
        DDPGConfig(**SMALL, noise="annealed", brake_burst_steps=0)
    with pytest.raises(ValueError, match="actor_preact_penalty"):
        DDPGConfig(**SMALL, actor_preact_penalty=-1.0)


def test_reward_scale_scales_the_replay_not_the_recorded_rewards():
    import ddpg_jax
    from ddpg_jax import HParams
    from ddpg_jax.probe_envs import RandomLengthEnv

    env = ddpg_jax.vmap_env(RandomLengthEnv(horizon=30, p_end=0.05))
    cfg = DDPGConfig(**{**SMALL, "n_episodes": None}, buffer_capacity=256, max_batch_size=16,
                     warmup_steps=200, total_steps=100, chunk_steps=100, noise="none")
    hp = HParams.reference(2).replace(batch_size=jnp.array([16, 16], jnp.int32))
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    runs = []
    for scale in (1.0, 0.01):
        tr = ddpg_jax.make_train(cfg.replace(reward_scale=scale), env, env.default_params())
        st = tr.run_chunk(tr.init(keys, hp))  # warm-up only: the same actions either way
        runs.append((np.asarray(st.buffer.reward[:, :100]), tr.results(st)["total_reward"]))
    (r1, tot1), (r2, tot2) = runs
    assert np.abs(r1).max() > 0
    np.testing.assert_allclose(r2, 0.01 * r1, rtol=1e-6)
    np.testing.assert_array_equal(tot1, tot2)
    with pytest.raises(ValueError, match="reward_scale"):
        DDPGConfig(**SMALL, reward_scale=0.0)


def test_target_smoothing_noise_is_scaled_clipped_and_inside_the_action_box():
    cfg = DDPGConfig(**SMALL, target_noise=0.2)
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg)
    obs = jax.random.normal(jax.random.PRNGKey(2), (20_000, 29))
    plain = target_action(actor, obs, cfg.replace(target_noise=0.0))
    np.testing.assert_array_equal(plain, target_action(actor, obs, cfg.replace(
        target_noise=0.0), jax.random.PRNGKey(3)))  # off: the key is not used
    a = np.asarray(target_action(actor, obs, cfg, jax.random.PRNGKey(3)))
    d = a - np.asarray(plain)
    lo, hi = np.asarray(cfg.action_low), np.asarray(cfg.action_high)
    assert (a >= lo).all() and (a <= hi).all()
    # steer's half-range is 1, the pedals' 0.5; the small init puts mu' mid-box for steer,
    # so its noise is unclipped by the bounds: std 0.2 (a clipped normal at 2.5 sigma)
    assert abs(d[:, 0].std() - 0.2) < 0.01, d[:, 0].std()
    assert np.abs(d[:, 0]).max() <= 0.5 + 1e-6 and np.abs(d[:, 1:]).max() <= 0.25 + 1e-6
    wide = np.asarray(target_action(actor, obs, cfg.replace(target_noise=10.0),
                                    jax.random.PRNGKey(3))) - np.asarray(plain)
    assert np.isclose(np.abs(wide[:, 0]).max(), 0.5, atol=1e-5)  # the clip holds
    with pytest.raises(ValueError, match="needs a key"):
        target_action(actor, obs, cfg)


def test_target_smoothing_changes_the_td_target_only_when_on():
    cfg = DDPGConfig(**SMALL, target_noise=0.2)
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg)
    critic = init_critic(jax.random.PRNGKey(4), 29, cfg)
    n = 64
    k = jax.random.split(jax.random.PRNGKey(6), 3)
    batch = Batch(jax.random.normal(k[0], (n, 29)), jnp.zeros((n, 3)), jnp.ones(n),
                  jax.random.normal(k[1], (n, 29)), jnp.zeros(n))
    off = td_target(actor, critic, batch, 0.99, cfg.replace(target_noise=0.0))
    on = td_target(actor, critic, batch, 0.99, cfg, jax.random.PRNGKey(7))
    assert not np.allclose(off, on)
    np.testing.assert_array_equal(on, td_target(actor, critic, batch, 0.99, cfg,
                                                jax.random.PRNGKey(7)))


def _twin_setup(**kw):
    cfg = DDPGConfig(**SMALL, twin_critics=True, **kw)
    lrn = learner_init(jax.random.PRNGKey(8), 29, 1e-3, 1e-3, cfg)
    k = jax.random.split(jax.random.PRNGKey(9), 3)
    n = cfg.max_batch_size
    batch = Batch(jax.random.normal(k[0], (n, 29)), jax.random.uniform(k[1], (n, 3)),
                  jnp.ones(n), jax.random.normal(k[2], (n, 29)), jnp.zeros(n))
    return cfg, lrn, batch


def test_twin_critics_are_two_independent_critics_and_the_target_takes_the_smaller():
    cfg, lrn, batch = _twin_setup()
    one = [jax.tree_util.tree_map(lambda x, i=i: x[i], lrn.critic) for i in (0, 1)]
    assert one[0]["out"]["w"].shape == init_critic(jax.random.PRNGKey(0), 29, cfg)["out"]["w"].shape
    assert not np.allclose(one[0]["h0"]["w"], one[1]["h0"]["w"])  # two different inits
    q = critic_values(lrn.critic, batch.next_obs, actor_apply(lrn.actor, batch.next_obs, cfg),
                      cfg)
    assert q.shape == (2, batch.reward.shape[0])
    single = cfg.replace(twin_critics=False)
    each = [td_target(lrn.target_actor, c, batch, 0.99, single) for c in one]
    y = td_target(lrn.target_actor, lrn.target_critic, batch, 0.99, cfg)
    np.testing.assert_allclose(y, np.minimum(*each), rtol=1e-6)
    assert (np.asarray(each[0]) != np.asarray(each[1])).any()  # the min is not trivial
    # the critic loss is the sum of both critics' losses; the actor follows the first
    w = batch_mask(batch.reward.shape[0], jnp.int32(32))
    np.testing.assert_allclose(
        critic_loss(lrn.critic, batch, y, w, cfg),
        sum(critic_loss(c, batch, y, w, single) for c in one), rtol=1e-5)
    np.testing.assert_allclose(actor_loss(lrn.actor, lrn.critic, batch, w, cfg),
                               actor_loss(lrn.actor, one[0], batch, w, single), rtol=1e-6)


def test_policy_delay_moves_actor_and_targets_only_every_dth_update():
    cfg, lrn, batch = _twin_setup(policy_delay=2)
    args = (batch, jnp.float32(0.99), jnp.float32(0.01), jnp.int32(32), cfg, None)
    moved = lambda a, b: not np.allclose(a["out"]["w"], b["out"]["w"])  # noqa: E731
    on, _, _ = ddpg_update(lrn, *args, update_index=jnp.int32(4))
    off, _, _ = ddpg_update(lrn, *args, update_index=jnp.int32(5))
    for new in (on, off):
        assert moved(new.critic, lrn.critic)  # the critic learns every update
    assert moved(on.actor, lrn.actor) and moved(on.target_critic, lrn.target_critic)
    assert moved(on.target_actor, lrn.target_actor)
    for f in ("actor", "target_actor", "target_critic"):
        np.testing.assert_array_equal(getattr(off, f)["out"]["w"], getattr(lrn, f)["out"]["w"])
    with pytest.raises(ValueError, match="update_index"):
        ddpg_update(lrn, *args)
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="policy_delay"):
            DDPGConfig(**SMALL, policy_delay=bad)


def test_td3_critics_both_converge_to_the_known_q_and_count_every_update():
    """Countdown (terminating, H = 5): both twins learn Q*(t); the critic updates every step,
    the actor every second one."""
    env1 = CountdownEnv(horizon=5, terminal=True)
    env = vmap_env(env1)
    cfg = DDPGConfig(actor_hidden=(32, 32), critic_hidden=(64, 64), buffer_capacity=2000,
                     max_batch_size=64, n_episodes=None, total_steps=3000, warmup_steps=64,
                     twin_critics=True, policy_delay=2, target_noise=0.2)
    gamma = 0.75
    hp = HParams.create([1e-4] * 2, [2e-3] * 2, [gamma] * 2, [0.02] * 2, [64, 32])
    st = make_train(cfg, env, env.default_params()).run(hp, jax.random.PRNGKey(0))
    assert np.asarray(st.stats.n_updates).tolist() == [3000 - 64 + 1] * 2
    assert st.learner.critic["out"]["w"].shape[:2] == (2, 2)  # whales x twins
    t = np.arange(5)
    obs = np.zeros((5, 29), np.float32)
    obs[:, 0] = t / 5  # a single-mode countdown leaves dim 1 at 0
    act = np.tile(np.array([0.0, 0.5, 0.5], np.float32), (5, 1))
    for i in range(2):
        crit = jax.tree_util.tree_map(lambda x: x[i], st.learner.critic)  # noqa: B023
        q = np.asarray(critic_values(crit, obs, act, cfg))
        for j in range(2):
            np.testing.assert_allclose(q[j], env1.q_star(t, gamma, True), rtol=0.08,
                                       err_msg=f"whale {i} twin {j}")


def test_pedal_head_never_accelerates_and_brakes_at_once_and_brakes_exactly_zero():
    cfg = DDPGConfig(**SMALL, pedal_head=True)
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg)
    assert actor["out"]["w"].shape == (16, 2) and cfg.actor_outputs == 2
    z = jnp.stack([jnp.linspace(-3, 3, 101), jnp.linspace(-3, 3, 101)], axis=-1)
    a = np.asarray(actor_output(z, cfg))
    assert a.shape == (101, 3)
    np.testing.assert_allclose(a[:, 0], np.tanh(np.linspace(-3, 3, 101)), atol=1e-6)
    assert (a[:, 1] * a[:, 2] == 0).all()  # accel and brake exclusive
    assert (a[51:, 2] == 0).all() and (a[51:, 1] > 0).all()  # p > 0: brake exactly 0
    np.testing.assert_allclose(a[:, 1] - a[:, 2], np.tanh(np.linspace(-3, 3, 101)), atol=1e-6)
    # the two-sigmoid actor's brake is exactly 0 only in saturation
    assert float(jax.nn.sigmoid(-3.0)) > 0.04
    # the DPG reaches the pedal on both sides of 0
    for p in (-1.0, 1.0):
        g = jax.grad(lambda x: jnp.sum(actor_output(jnp.array([0.0, x]), cfg)[1:]
                                       * jnp.array([1.0, 2.0])))(p)
        assert abs(float(g)) > 0.1
    obs = jax.random.normal(jax.random.PRNGKey(2), (8, 29))
    assert actor_apply(actor, obs, cfg).shape == (8, 3)
    with pytest.raises(ValueError, match="pedal_head"):
        DDPGConfig(**SMALL, pedal_head=True, actor_heads=("tanh", "sigmoid", "linear"))


def test_pedal_head_penalty_covers_both_outputs():
    cfg = DDPGConfig(**SMALL, pedal_head=True, actor_preact_penalty=1.0)
    actor = init_actor(jax.random.PRNGKey(1), 29, cfg)
    actor = {**actor, "out": {"w": jnp.zeros_like(actor["out"]["w"]), "b": jnp.array([1.0, 3.0])}}
    critic = jax.tree_util.tree_map(jnp.zeros_like, init_critic(jax.random.PRNGKey(4), 29, cfg))
    obs = jnp.zeros((8, 29))
    batch = Batch(obs, jnp.zeros((8, 3)), jnp.zeros(8), obs, jnp.zeros(8))
    w = batch_mask(8, jnp.int32(8))
    np.testing.assert_allclose(actor_loss(actor, critic, batch, w, cfg), (1.0 + 9.0) / 2,
                               rtol=1e-6)
