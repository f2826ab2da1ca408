"""benchmarks.critic_bias: discounted returns and the relative bias of a known critic."""

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks.critic_bias import bias_rows, markdown, returns
from ddpg_jax import DDPGConfig, HParams
from ddpg_jax.checkpoint import Agent, save_agent
from ddpg_jax.networks import init_actor, init_critic


def test_returns_are_the_discounted_sums_from_each_step():
    r = np.array([1.0, 2.0, 3.0])
    np.testing.assert_allclose(returns(r, 0.5), [1 + 0.5 * 2 + 0.25 * 3, 2 + 0.5 * 3, 3])


def _agent(tmp_path, q_value: float, twin: bool = False):
    """A full-throttle actor and a critic that outputs exactly q_value everywhere."""
    cfg = DDPGConfig(actor_hidden=(8,), critic_hidden=(8, 8), twin_critics=twin)
    actor = init_actor(jax.random.PRNGKey(0), 29, cfg)
    actor["out"] = {"w": jnp.zeros_like(actor["out"]["w"]), "b": jnp.array([0.0, 10.0, -10.0])}
    critic = jax.tree_util.tree_map(jnp.zeros_like, init_critic(jax.random.PRNGKey(1), 29, cfg))
    critic["out"]["b"] = jnp.full((1,), q_value)
    if twin:  # the second twin is 100 lower: the smaller one is seen apart from the first
        critic = jax.tree_util.tree_map(lambda x: jnp.stack([x, x]), critic)
        critic["out"]["b"] = critic["out"]["b"].at[1].add(-100.0)
    add = lambda t: jax.tree_util.tree_map(lambda x: x[None], t)  # noqa: E731
    path = tmp_path / "a.agent.msgpack"
    save_agent(path, Agent(add(actor), add(critic), HParams.reference(1), cfg))
    return path


def test_a_zero_critic_is_biased_by_minus_one_and_twins_report_both(tmp_path):
    # full throttle, wheel straight: off the road at Aalborg's first corner (~190 m)
    row = bias_rows(_agent(tmp_path, 0.0), max_steps=1500)[0]
    assert row["crashed"] and 150.0 < row["distance_m"] < 260.0 and row["steps"] < 1500
    # (0 - mean G) / mean |G|: -1 but for the few negative returns at the crash
    assert -1.0 <= row["bias_q1"] < -0.95 and -1.0 <= row["crash_bias_q1"] < -0.9
    cut = bias_rows(_agent(tmp_path, 0.0), max_steps=300)[0]  # truncated: its tail left out
    assert not cut["crashed"] and cut["bias_q1"] is None and cut["crash_bias_q1"] is None
    twin = bias_rows(_agent(tmp_path, 50.0, twin=True), max_steps=1500)[0]
    # the same path; Q1 = 50 and Qmin = -50 everywhere: +-50 / mean|G| about the zero critic's
    assert twin["distance_m"] == row["distance_m"]
    assert twin["bias_q1"] > row["bias_q1"] > twin["bias_qmin"]
    np.testing.assert_allclose(twin["bias_q1"] + twin["bias_qmin"], 2 * row["bias_q1"],
                               atol=2e-4)
    assert "| a.agent.msgpack | 0 |" in markdown([row, twin])
