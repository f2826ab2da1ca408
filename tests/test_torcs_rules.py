"""Real TORCS under the named episode rules (sim_track.rules): a fixed action sequence that
drives off the road on Aalborg ends the episode there under "paper" and goes on under
"reference" (the barriers hold the car); the native step equals the Python step bit for bit
under both rule sets; config ids differ between them."""

from __future__ import annotations

import functools

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import torcs_bridge
from sim_track import rules as rules_lib
from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge import host_call, native
from torcs_bridge.batch_env import TorcsBatchEnv

pytestmark = torcs_marks(300)

# full throttle down the start straight, a left turn into the barrier side, then on
ACTIONS = np.array([[0.0, 1.0, 0.0]] * 150 + [[0.3, 0.5, 0.0]] * 60 + [[0.0, 0.5, 0.0]] * 190,
                   np.float32)
PY_MODE = "direct" if host_call.DIRECT_AVAILABLE else "io_callback"


def _gym_episode(rules: str) -> dict[str, np.ndarray]:
    env = gym.make("Torcs-Aalborg-v0", rules=rules, prelaunch=False)
    try:
        env.reset(seed=0)
        rows = []
        for a in ACTIONS:
            obs, r, term, trunc, info = env.step(a)
            rows.append((obs[20], term, trunc, info["off_track"], info["backwards"],
                         info["no_progress"]))
            if term or trunc:
                break
        cols = list(zip(*rows, strict=True))
        return {k: np.asarray(v) for k, v in zip(
            ("track_pos", "terminated", "truncated", "off_track", "backwards", "no_progress"),
            cols, strict=True)}
    finally:
        env.close()


@functools.cache
def _episodes() -> dict[str, dict[str, np.ndarray]]:
    return {r: _gym_episode(r) for r in ("paper", "reference")}


def test_paper_rules_end_the_episode_off_the_road():
    ep = _episodes()["paper"]
    end = len(ep["terminated"]) - 1
    assert ep["terminated"][end] and ep["off_track"][end]
    assert not ep["backwards"][end] and not ep["no_progress"][end]
    assert abs(ep["track_pos"][end]) > 1.0 and (np.abs(ep["track_pos"][:end]) <= 1.0).all()
    assert 150 < end < 300


def test_reference_rules_drive_on_past_that_step():
    paper, ref = _episodes()["paper"], _episodes()["reference"]
    end = len(paper["terminated"]) - 1
    np.testing.assert_array_equal(ref["track_pos"][:end + 1], paper["track_pos"])
    assert ref["off_track"][end] and not ref["terminated"][end]
    assert len(ref["terminated"]) == len(ACTIONS)  # no end at all: backwards never happens
    assert not ref["terminated"].any() and ref["off_track"][end:].sum() > 100


def _batch_run(mode: str, rules: str) -> tuple[list[np.ndarray], dict[str, int]]:
    if mode == "native":  # the factory's env (native step by default when built)
        benv, params = torcs_bridge.make_batch_env("aalborg", max_steps=10_000, n=1,
                                                   purpose=f"test-rules-{rules}",
                                                   prelaunch=False, rules=rules)
        assert benv.host_call_mode == "native"
    else:
        benv = TorcsBatchEnv(1, host_call_mode=mode)
        params = benv.default_params("aalborg", max_steps=10_000, rules=rules)
    assert params.rules() == rules_lib.rules(rules)
    keys = jax.random.split(jax.random.key(0), 1)

    @jax.jit
    def run(acts):
        obs, st = benv.reset(keys, params)

        def body(c, a):
            obs, st = c
            obs2, st2, r, te, tr, info = benv.step(keys, st, a[None], params)
            return (obs2, st2), (obs2, r, te, tr, info, st2.t, st2.no_progress, st2.distance)

        return jax.lax.scan(body, (obs, st), acts)[1]

    try:
        out = jax.device_get(run(jnp.asarray(ACTIONS)))
        return jax.tree_util.tree_leaves(out), dict(benv.calls)
    finally:
        benv.close()


@pytest.mark.parametrize("rules", ["paper", "reference"])
def test_native_step_equals_the_python_step_under_both_rule_sets(rules):
    ref, _ = _batch_run(PY_MODE, rules)
    got, calls = _batch_run("native", rules)
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    # leaves in tree order: obs, reward, terminated, ...; the rules took effect in both
    te = got[2][:, 0]
    end = len(_episodes()["paper"]["terminated"]) - 1
    if rules == "paper":
        assert te[end] and not te[:end].any() and calls["finish_native"] >= 1
    else:
        assert not te.any()


def test_config_ids_differ_between_rule_sets():
    ids = {native.config_id("aalborg", rules_lib.rules(r)) for r in ("paper", "reference")}
    ids.add(native.config_id("aalborg", rules_lib.rules("paper", barrier_track_pos=1.3)))
    assert len(ids) == 3


def test_params_keep_a_given_rules_fields():
    benv = TorcsBatchEnv(1, host_call_mode=PY_MODE)
    try:
        given = rules_lib.EpisodeRules(max_steps=321, offroad_ends=False)
        assert benv.default_params("aalborg", rules=given).rules() == given
        p = benv.default_params("aalborg", rules="reference", no_progress_steps=100)
        assert (p.offroad_ends, p.no_progress_steps, p.max_steps) == (False, 100, 10_000)
        with pytest.raises(ValueError, match="unknown rule set"):
            benv.default_params("aalborg", rules="gym_torcs")
    finally:
        benv.close()
