"""Real TORCS: the batched io_callback env in a jitted scan, two instances in parallel,
kill-and-recover, SCR-mode invalid episodes, and the gymnasium env checker."""

from __future__ import annotations

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge import host_call
from torcs_bridge.batch_env import TorcsBatchEnv
from torcs_bridge.launcher import RaceConfig
from torcs_bridge.pool import EpisodeRules, TorcsPool

pytestmark = torcs_marks(240)


def axis_policy(obs: jax.Array) -> jax.Array:
    """Steer back to the axis (SCR signs), light throttle: a car that stays on the road."""
    steer = jnp.clip(obs[:, 0] * 10.0 - obs[:, 20] * 0.1, -1.0, 1.0)
    return jnp.stack([steer, jnp.full_like(steer, 0.4), jnp.zeros_like(steer)], axis=1)


@pytest.mark.parametrize("host_call_mode", ["native"] + [
    m for m in host_call.MODES if m != "direct" or host_call.DIRECT_AVAILABLE])
def test_batched_env_in_jitted_scan_two_instances(host_call_mode):
    n, steps, max_steps = 2, 400, 150
    benv = TorcsBatchEnv(n, host_call_mode=host_call_mode)
    params = benv.default_params(track="aalborg", max_steps=max_steps)
    traces = {"n": 0}

    @jax.jit
    def rollout(keys):
        traces["n"] += 1
        obs, st = benv.reset(keys, params)

        def body(c, _):
            obs, st = c
            a = axis_policy(obs)
            # one car brakes hard and never moves: the no-progress rule ends its episodes
            a = a.at[1].set(jnp.array([0.0, 0.0, 1.0]))
            obs2, st2, r, te, tr, info = benv.step(keys, st, a, params)
            return (obs2, st2), (obs, obs2, r, te, tr, info, st2.t)

        return jax.lax.scan(body, (obs, st), None, length=steps)

    try:
        keys = jax.random.split(jax.random.key(0), n)
        _, (obs_in, obs_out, r, te, tr, info, t) = jax.device_get(rollout(keys))
        assert obs_out.shape == (steps, n, 29) and obs_out.dtype == np.float32
        assert r.shape == (steps, n) and te.dtype == np.bool_
        # car 0: truncated every max_steps steps, never terminated
        assert not te[:, 0].any() and tr[:, 0].sum() == steps // max_steps
        assert np.flatnonzero(tr[:, 0])[0] == max_steps - 1
        # car 1: terminated by no progress after 100 steps, then again
        assert te[:, 1].sum() >= 3 and info["no_progress"][:, 1].sum() == te[:, 1].sum()
        done = te | tr
        # auto-reset: after done the obs is a start obs; terminal_obs is the pre-reset one
        first = obs_in[0]
        np.testing.assert_array_equal(obs_out[done[:, 0], 0], np.broadcast_to(
            first[0], obs_out[done[:, 0], 0].shape))
        assert (info["terminal_obs"][done] != obs_out[done]).any()
        np.testing.assert_array_equal(info["terminal_obs"][~done], obs_out[~done])
        # distance: the sum over an episode is the metres raced
        ep = slice(0, max_steps)
        assert info["distance"][ep, 0].sum() == pytest.approx(
            info["distance_raced"][max_steps - 1, 0], abs=0.05)
        assert info["distance"][ep, 0].sum() > 5.0  # from rest, 3 s at 40 % throttle
        assert (t[:, 0][done[:, 0]] == 0).all()
        # deterministic: every episode of car 0 is the same
        np.testing.assert_array_equal(r[0:max_steps, 0], r[max_steps:2 * max_steps, 0])
        # a second call runs again without re-tracing
        rollout(keys)
        assert traces["n"] == 1 and benv.calls["reset"] == 2
        assert benv.pool.stats.spare_hits > 0
        procs = [p for s in benv.pool.slots for p in (s.proc, s.spare) if p is not None]
        assert len(procs) == 2 * n
    finally:
        benv.close()
    # close ended every process of the pool and removed its scratch dir
    assert all(p.returncode() is not None and not p.scratch.exists() for p in procs)


def _rollout(mode: str, chunks: int, length: int, max_steps: int, kill_after: int | None = None):
    """Two cars (car 1 brakes: no-progress ends) through the env in jitted scans of `length`
    steps; slot 0's TORCS is killed after chunk `kill_after`. (outputs, pool stats, calls)."""
    n = 2
    benv = TorcsBatchEnv(n, host_call_mode=mode)
    params = benv.default_params(track="aalborg", max_steps=max_steps)
    keys = jax.random.split(jax.random.key(0), n)

    @jax.jit
    def chunk(obs, st):
        def body(c, _):
            obs, st = c
            a = axis_policy(obs).at[1].set(jnp.array([0.0, 0.0, 1.0]))
            obs2, st2, r, te, tr, info = benv.step(keys, st, a, params)
            return (obs2, st2), (obs2, r, te, tr, info, st2.t, st2.no_progress, st2.distance)

        return jax.lax.scan(body, (obs, st), None, length=length)

    try:
        obs, st = jax.jit(benv.reset)(keys, params)
        outs = []
        for k in range(chunks):
            (obs, st), out = chunk(obs, st)
            outs.append(jax.device_get(out))
            if k == kill_after:
                benv.pool.kill_slot(0)
        stacked = jax.tree_util.tree_map(lambda *x: np.concatenate(x), *outs)
        return stacked, benv.pool.stats, dict(benv.calls)
    finally:
        benv.close()


def test_native_step_equals_the_python_step_and_recovers_a_killed_instance():
    """The C++ step (default) gives the Python step's results bit for bit, over episode ends
    (truncation, no-progress termination, auto-reset), calling Python only at those steps;
    and a TORCS killed mid-episode under the native step is relaunched and replayed exactly."""
    ref, ref_stats, _ = _rollout("direct", 4, 100, max_steps=150)
    got, stats, calls = _rollout("native", 4, 100, max_steps=150)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(ref), strict=True):
        np.testing.assert_array_equal(a, b)
    done = got[2] | got[3]
    assert done[:, 0].sum() == 2 and done[:, 1].sum() >= 3  # both kinds of episode end
    assert calls["finish_native"] == done.any(axis=1).sum()  # Python only at episode ends
    assert stats.episodes == ref_stats.episodes
    killed, kstats, _ = _rollout("native", 4, 100, max_steps=150, kill_after=1)
    for a, b in zip(jax.tree_util.tree_leaves(killed), jax.tree_util.tree_leaves(ref),
                    strict=True):
        np.testing.assert_array_equal(a, b)  # the episode goes on as if nothing happened
    assert kstats.faults_detected == 1 and kstats.retries == 1
    assert kstats.replay_mismatches == 0 and kstats.episodes_cut == 0
    assert kstats.replayed_steps == 200 - 150 + 1  # car 0's episode since its truncation


def _run_pool(kill_at: int | None, steps: int = 300) -> tuple[np.ndarray, TorcsPool]:
    pool = TorcsPool(1, prelaunch=False)
    try:
        core = pool.reset("aalborg", EpisodeRules(max_steps=10_000))
        obs = [core[0, :29]]
        o = pool.step(np.zeros((1, 3)))["obs"]
        for k in range(steps):
            if k == kill_at:
                pool.kill_slot(0)
            a = np.array([[np.clip(o[0, 0] * 10 - o[0, 20] * 0.1, -1, 1), 0.4, 0.0]])
            out = pool.step(a)
            assert not (out["terminated"] | out["truncated"]).any()
            o = out["obs"]
            obs.append(o[0])
        return np.asarray(obs), pool
    finally:
        pool.close()


def test_kill_and_recover_replays_the_episode_exactly():
    ref, _ = _run_pool(None)
    got, pool = _run_pool(kill_at=150)
    st = pool.stats
    # replayed: the first step, 150 more, and the one whose answer was lost
    assert st.faults_detected == 1 and st.retries == 1 and st.replayed_steps == 152
    assert st.replay_mismatches == 0 and st.episodes_cut == 0 and st.episodes == 1
    np.testing.assert_array_equal(got, ref)  # the whale's episode goes on as if nothing happened


def test_other_instances_carry_on_when_one_is_killed():
    pool = TorcsPool(2, prelaunch=False)
    try:
        pool.reset("aalborg", EpisodeRules(max_steps=10_000))
        a = np.array([[0.0, 0.3, 0.0], [0.0, 0.3, 0.0]])
        for _ in range(20):
            pool.step(a)
        other_pid = pool.slots[1].proc.proc.pid
        pool.kill_slot(0)
        out = pool.step(a)
        assert not out["fault"].any() and pool.stats.retries == 1
        assert pool.slots[1].proc.proc.pid == other_pid  # untouched
        assert pool.slots[0].t == pool.slots[1].t == 21
    finally:
        pool.close()


def test_scr_mode_episode_with_timeouts_is_invalid_and_retried():
    pool = TorcsPool(1, race=RaceConfig(mode="scr", step_ms=0), prelaunch=False,
                     max_timeouts=0)
    try:
        pool.reset("aalborg", EpisodeRules(max_steps=10_000))
        invalid = False
        for _ in range(50):
            out = pool.step(np.array([[0.0, 0.3, 0.0]]))
            if out["invalid"][0]:
                invalid = True
                assert out["truncated"][0] and not out["terminated"][0]
                break
        assert invalid and pool.stats.invalid_episodes >= 1 and pool.stats.episodes >= 2
    finally:
        pool.close()


def test_gym_env_passes_checker_and_drives():
    from gymnasium.utils.env_checker import check_env

    import torcs_bridge  # noqa: F401  (registers the ids)

    env = gym.make("Torcs-Aalborg-v0", max_steps=60)
    try:
        check_env(env.unwrapped, skip_render_check=True)
        obs, _ = env.reset(seed=0)
        total, n = 0.0, 0
        while True:
            obs, r, te, tr, info = env.step(np.array([0.0, 0.5, 0.0], np.float32))
            total, n = total + r, n + 1
            if te or tr:
                break
        assert (n, te, tr) == (60, False, True) and total > 0.0
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(3, np.float32))
    finally:
        env.close()
    assert "Torcs-Alpine1-v0" in gym.registry


def test_fault_past_the_retry_budget_cuts_the_episode_not_the_whale():
    pool = TorcsPool(1, prelaunch=False, max_retries=0)
    try:
        first = pool.reset("aalborg", EpisodeRules(max_steps=10_000))
        a = np.array([[0.0, 0.5, 0.0]])
        for _ in range(30):
            last = pool.step(a)
        pool.kill_slot(0)
        out = pool.step(a)
        assert out["fault"][0] and out["truncated"][0] and not out["terminated"][0]
        np.testing.assert_array_equal(out["terminal_obs"], last["obs"])  # last good message
        np.testing.assert_allclose(out["obs"][0], pool_first_obs(first), rtol=0, atol=1e-6)
        assert pool.stats.episodes_cut == 1 and pool.stats.episodes == 2
        assert not pool.step(a)["fault"][0]  # and the whale drives on
    finally:
        pool.close()


def pool_first_obs(core: np.ndarray) -> np.ndarray:
    from torcs_bridge.pool import raw_obs

    return raw_obs(core)[0]


def test_scr_mode_invalid_episodes_are_not_scored_by_the_trainer():
    """SCR-compatible mode without waiting: episodes go invalid on client timeouts; the DDPG
    trainer drops them from the fitness and the records and drives others in their place."""
    import ddpg_jax
    from ddpg_jax import DDPGConfig, HParams

    pool = TorcsPool(1, race=RaceConfig(mode="scr", step_ms=0), prelaunch=False,
                     max_timeouts=0)
    benv = TorcsBatchEnv(1, pool=pool)
    try:
        params = benv.default_params(track="aalborg", max_steps=40)
        cfg = DDPGConfig(actor_hidden=(8,), critic_hidden=(8, 8), buffer_capacity=256,
                         max_batch_size=8, warmup_steps=8, n_episodes=2, max_episode_steps=40,
                         chunk_steps=100)
        tr = ddpg_jax.make_train(cfg, benv, params)
        hp = HParams.reference(1, batch_size=[8])
        state = tr.run(hp, jax.random.PRNGKey(0))
        res, prog = tr.results(state), tr.progress(state)
        k = int(prog["episodes"][0])  # scored episodes
        assert pool.stats.invalid_episodes >= 1
        assert prog["steps"][0] > res["episode_steps"][0, :k].sum()  # invalid ones were driven
        assert res["fitness"][0] == pytest.approx(res["episode_reward"][0, :k].sum(), abs=1e-3)
    finally:
        benv.close()


def test_gym_env_takes_the_gearbox_hysteresis():
    from torcs_bridge.gym_env import TorcsEnv

    with pytest.raises(ValueError, match="gear_down_margin_kmh.*0 .*20, got 25"):
        TorcsEnv(max_steps=10, gear_down_margin_kmh=25.0, prelaunch=False)
    env = TorcsEnv(max_steps=10, gear_down_margin_kmh=3.0, prelaunch=False)
    try:
        assert env.pool.gear_margin == 3.0
        env.reset(seed=0)
        obs, r, te, tr, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))
        assert obs.shape == (29,) and not te
    finally:
        env.close()
