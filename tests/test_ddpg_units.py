"""Unit tests of ddpg_jax pieces: networks, masked losses, replay, OU noise, config."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddpg_jax import DDPGConfig, HParams
from ddpg_jax.config import check_hparams
from ddpg_jax.losses import actor_loss, batch_mask, critic_loss, td_target
from ddpg_jax.networks import actor_apply, critic_apply, init_actor, init_critic
from ddpg_jax.noise import ou_reset, ou_step
from ddpg_jax.replay import Batch, buffer_add, buffer_init, buffer_sample

SMALL = DDPGConfig(actor_hidden=(16, 16), critic_hidden=(24, 24), max_batch_size=32,
                   buffer_capacity=64, n_episodes=1)


init_actor = jax.jit(init_actor, static_argnums=(1, 2))
init_critic = jax.jit(init_critic, static_argnums=(1, 2))
buffer_add = jax.jit(buffer_add)
actor_apply = jax.jit(actor_apply, static_argnums=2)
critic_apply = jax.jit(critic_apply)


def _batch(key, n=32, d=29):
    ks = jax.random.split(key, 5)
    return Batch(jax.random.normal(ks[0], (n, d)), jax.random.uniform(ks[1], (n, 3)),
                 jax.random.normal(ks[2], (n,)), jax.random.normal(ks[3], (n, d)),
                 (jax.random.uniform(ks[4], (n,)) < 0.3).astype(jnp.float32))


def test_table3_shapes_and_output_init():
    cfg = DDPGConfig()
    a = init_actor(jax.random.PRNGKey(0), 29, cfg)
    c = init_critic(jax.random.PRNGKey(1), 29, cfg)
    assert a["h0"]["w"].shape == (29, 300) and a["h1"]["w"].shape == (300, 300)
    assert a["out"]["w"].shape == (300, 3)
    assert c["h0"]["w"].shape == (29, 600) and c["h1"]["w"].shape == (600, 600)
    assert c["a1"]["w"].shape == (3, 600) and c["out"]["w"].shape == (600, 1)
    for p in (a["out"], c["out"]):
        assert float(jnp.max(jnp.abs(p["w"]))) <= 3e-3 and float(jnp.max(jnp.abs(p["b"]))) <= 3e-3
    assert float(jnp.max(jnp.abs(a["h0"]["w"]))) > 3e-3  # hidden layers: fan-in init


def test_actor_heads_bounds():
    p = init_actor(jax.random.PRNGKey(0), 29, SMALL)
    p = jax.tree_util.tree_map(lambda x: np.asarray(x) * 50.0, p)  # saturate the heads
    a = actor_apply(p, jax.random.normal(jax.random.PRNGKey(1), (256, 29)) * 5, SMALL)
    assert float(a[:, 0].min()) < -0.9 and float(a[:, 0].max()) > 0.9
    assert float(a[:, 0].min()) >= -1 and float(a[:, 1:].min()) >= 0 and float(a.max()) <= 1
    assert float(a[:, 1:].min()) < 0.1  # sigmoid heads reach near 0, unlike tanh


def test_critic_action_enters_second_layer():
    p = init_critic(jax.random.PRNGKey(0), 29, SMALL)
    s = np.ones((4, 29), np.float32)
    q1 = critic_apply(p, s, np.zeros((4, 3), np.float32))
    q2 = critic_apply(p, s, np.ones((4, 3), np.float32))
    assert not np.allclose(q1, q2)
    p0 = dict(p, a1={"w": np.zeros(p["a1"]["w"].shape, np.float32)})
    np.testing.assert_array_equal(critic_apply(p0, s, np.zeros((4, 3), np.float32)),
                                  critic_apply(p0, s, np.ones((4, 3), np.float32)))


@pytest.mark.parametrize("b", [1, 7, 32])
def test_masked_gradient_equals_plain_gradient(b):
    key = jax.random.PRNGKey(b)
    ka, kc, kb = jax.random.split(key, 3)
    actor, critic = init_actor(ka, 29, SMALL), init_critic(kc, 29, SMALL)
    batch = _batch(kb)
    y = td_target(actor, critic, batch, 0.9, SMALL)
    w = batch_mask(32, jnp.int32(b))
    first = jax.tree_util.tree_map(lambda x: x[:b], batch)

    def plain_critic(c):
        return jnp.mean((y[:b] - critic_apply(c, first.obs, first.action)) ** 2)

    def plain_actor(a):
        return -jnp.mean(critic_apply(critic, first.obs, actor_apply(a, first.obs, SMALL)))

    for masked, plain, p in (
        (lambda c: critic_loss(c, batch, y, w), plain_critic, critic),
        (lambda a: actor_loss(a, critic, batch, w, SMALL), plain_actor, actor),
    ):
        lm, gm = jax.jit(jax.value_and_grad(masked))(p)
        lp, gp = jax.jit(jax.value_and_grad(plain))(p)
        np.testing.assert_allclose(lm, lp, rtol=1e-5, atol=1e-7)
        jax.tree_util.tree_map(
            lambda x, z: np.testing.assert_allclose(x, z, rtol=1e-4, atol=1e-7), gm, gp)


def test_masked_gradient_vmapped_over_whales_with_different_sizes():
    sizes = jnp.array([3, 32, 17], jnp.int32)
    kc, kb = jax.random.split(jax.random.PRNGKey(9))
    critic = init_critic(kc, 29, SMALL)
    batch = _batch(kb)
    y = batch.reward
    masked = jax.vmap(lambda b: jax.grad(critic_loss)(critic, batch, y, batch_mask(32, b)))
    g = jax.jit(masked)(sizes)

    def plain(c, b):
        return jnp.mean((y[:b] - critic_apply(c, batch.obs[:b], batch.action[:b])) ** 2)

    for i, b in enumerate(np.asarray(sizes).tolist()):
        gp = jax.jit(jax.grad(plain), static_argnums=1)(critic, b)
        for x, z in zip(jax.tree_util.tree_leaves(g), jax.tree_util.tree_leaves(gp), strict=True):
            np.testing.assert_allclose(x[i], z, rtol=1e-4, atol=1e-7)


def test_td_target_terminated_does_not_bootstrap():
    ka, kc = jax.random.split(jax.random.PRNGKey(0))
    actor, critic = init_actor(ka, 29, SMALL), init_critic(kc, 29, SMALL)
    batch = _batch(jax.random.PRNGKey(1))
    y = td_target(actor, critic, batch, 0.5, SMALL)
    q = critic_apply(critic, batch.next_obs, actor_apply(actor, batch.next_obs, SMALL))
    t = np.asarray(batch.terminated) > 0
    assert t.any() and (~t).any()
    np.testing.assert_allclose(np.asarray(y)[t], np.asarray(batch.reward)[t])
    np.testing.assert_allclose(np.asarray(y)[~t], np.asarray(batch.reward + 0.5 * q)[~t],
                               rtol=1e-6)


def test_replay_ring_and_valid_flag():
    buf = buffer_init(4, 2, 3)
    for i in range(6):
        buf = buffer_add(buf, jnp.full(2, i, jnp.float32), jnp.zeros(3), jnp.float32(i),
                         jnp.zeros(2), jnp.bool_(i % 2), jnp.bool_(True))
    assert int(buf.size) == 4 and int(buf.ptr) == 2
    np.testing.assert_array_equal(buf.reward, [4, 5, 2, 3])
    np.testing.assert_array_equal(buf.terminated, [0, 1, 0, 1])
    same = buffer_add(buf, jnp.ones(2), jnp.ones(3), jnp.float32(99), jnp.ones(2),
                      jnp.bool_(True), jnp.bool_(False))
    jax.tree_util.tree_map(np.testing.assert_array_equal, same, buf)
    part = buffer_init(100, 2, 3)
    for i in range(5):
        part = buffer_add(part, jnp.zeros(2), jnp.zeros(3), jnp.float32(i + 1), jnp.zeros(2),
                          jnp.bool_(False), jnp.bool_(True))
    s = jax.jit(buffer_sample, static_argnums=2)(jax.random.PRNGKey(0), part, 512)
    assert set(np.unique(s.reward).tolist()) == {1.0, 2.0, 3.0, 4.0, 5.0}


def test_ou_noise_mean_reversion_and_stationary_std():
    cfg = DDPGConfig(n_episodes=1, ou_theta=(0.15, 1.0, 0.5), ou_mu=(0.0, 0.5, -0.1),
                     ou_sigma=(0.2, 0.1, 0.05))

    def body(x, k):
        x = ou_step(k, x, cfg)
        return x, x

    xs = jax.lax.scan(body, ou_reset(cfg), jax.random.split(jax.random.PRNGKey(0), 40_000))[1]
    th, sg = np.array(cfg.ou_theta), np.array(cfg.ou_sigma)
    std = sg / np.sqrt(1 - (1 - th) ** 2)  # AR(1) stationary std with dt = 1
    np.testing.assert_allclose(np.asarray(xs[1000:]).std(0), std, rtol=0.1)
    np.testing.assert_allclose(np.asarray(xs[1000:]).mean(0), cfg.ou_mu, atol=0.1)
    lag1 = [np.corrcoef(xs[1000:-1, i], xs[1001:, i])[0, 1] for i in range(3)]
    np.testing.assert_allclose(lag1, 1 - th, atol=0.05)


def test_config_and_hparams_errors_name_the_field():
    with pytest.raises(ValueError, match="n_episodes"):
        DDPGConfig(n_episodes=10, total_steps=10)
    with pytest.raises(ValueError, match="actor_heads"):
        DDPGConfig(actor_heads=("tanh", "relu", "sigmoid"))
    with pytest.raises(ValueError, match="ou_sigma"):
        DDPGConfig(ou_sigma=(0.2,))
    with pytest.raises(ValueError, match="batch_size"):
        check_hparams(HParams.create([1e-4], [1e-3], [0.9], [1e-3], [600]),
                      DDPGConfig(max_batch_size=512))
    with pytest.raises(ValueError, match="gamma"):
        check_hparams(HParams.create([1e-4], [1e-3], [1.5], [1e-3], [64]), DDPGConfig())
    with pytest.raises(ValueError, match="shape"):
        HParams.create([1e-4, 1e-4], [1e-3], [0.9], [1e-3], [64])
    hp = HParams.create(1e-4, 1e-3, 0.99, 1e-3, 63.7)
    assert hp.batch_size.dtype == jnp.int32 and int(hp.batch_size[0]) == 64 and hp.n == 1


def test_benchmark_fused_adam_equals_the_optax_update():
    """benchmarks.ddpg_updates times a hand-fused Adam + soft update against ddpg_update;
    the comparison only means something if both compute the same update."""
    from benchmarks.ddpg_updates import fused_update
    from ddpg_jax.learner import ddpg_update, learner_init

    cfg = DDPGConfig(actor_hidden=(16, 16), critic_hidden=(24, 24), max_batch_size=32,
                     n_episodes=1)
    learner = learner_init(jax.random.PRNGKey(0), 29, jnp.float32(1e-3), jnp.float32(1e-2), cfg)
    batch = _batch(jax.random.PRNGKey(1))
    args = (jnp.float32(0.99), jnp.float32(0.01), jnp.int32(20), cfg)
    ref, fused = learner, learner
    for _ in range(3):
        ref, c_ref, a_ref = ddpg_update(ref, batch, *args)
        fused, c_f, a_f = fused_update(fused, batch, *args)
    np.testing.assert_allclose(c_f, c_ref, rtol=1e-5)
    assert jax.tree_util.tree_structure(fused) == jax.tree_util.tree_structure(ref)
    for x, y in zip(jax.tree_util.tree_leaves(fused), jax.tree_util.tree_leaves(ref),
                    strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-5)  # steps are lr = 1e-2
    moved = jax.tree_util.tree_leaves(jax.tree_util.tree_map(
        lambda a, b: jnp.max(jnp.abs(a - b)), fused.target_actor, learner.target_actor))
    assert max(float(m) for m in moved) > 0  # the targets did move
