"""sim_track.rules: the named rule sets, their validation, and the one rule function giving
the same answers with plain floats (the TORCS pool), NumPy and jax.numpy (the JAX env)."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import rules as R


def test_named_sets_are_the_paper_and_the_reference_rules():
    paper, ref = R.rules("paper"), R.rules("reference")
    assert paper == R.EpisodeRules() == R.RULE_SETS["paper"]
    assert (paper.offroad_ends, paper.min_progress_kmh, paper.no_progress_steps) == \
        (True, 5.0, 100)
    # gym_torcs.py of yanpanlau/DDPG-Keras-Torcs: off-road and no-progress checks commented
    # out (its limit 5 km/h), backwards always on
    assert (ref.offroad_ends, ref.min_progress_kmh, ref.no_progress_steps) == (False, 5.0, 0)
    assert R.rules("reference", no_progress_steps=100, max_steps=77) == dataclasses.replace(
        ref, no_progress_steps=100, max_steps=77)
    assert R.rules(ref, min_progress_kmh=None) is ref  # None: keep the set's value
    # the keyword names and positional order of the old torcs_bridge.pool.EpisodeRules
    assert R.EpisodeRules(500, 3.0, 7) == R.EpisodeRules(max_steps=500, min_progress_kmh=3.0,
                                                        no_progress_steps=7)


@pytest.mark.parametrize("call, match", [
    (lambda: R.rules("papr"), r"unknown rule set 'papr'; allowed: \['paper', 'reference'\]"),
    (lambda: R.rules("paper", offroad=False), r"unknown field\(s\) \['offroad'\]; allowed"),
    (lambda: R.rules("paper", no_progress_steps=-1), r"no_progress_steps: must be"),
    (lambda: R.rules("paper", max_steps=0), r"max_steps: must be"),
    (lambda: R.rules("paper", offroad_ends="yes"), r"offroad_ends: must be True or False"),
    (lambda: R.rules("paper", barrier_track_pos=0.9), r"barrier_track_pos: must be > 1"),
    (lambda: R.rules("paper", min_progress_kmh=float("nan")), r"min_progress_kmh: must be"),
])
def test_bad_rules_raise_naming_the_field_or_set(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def _inputs(n, seed=0):
    rng = np.random.default_rng(seed)
    tp = rng.uniform(-2.0, 2.0, n)
    tp[:8] = [1.0, -1.0, 1.0000001, -1.0000001, 0.0, 1.6, -1.6000001, 1.5999999]
    ang = rng.uniform(-math.pi, math.pi, n)
    ang[8:12] = [math.pi / 2, -math.pi / 2, 0.0, math.pi]
    sx = rng.uniform(-20.0, 40.0, n)
    sx[12:14] = [5.0, 0.0]
    cnt = rng.integers(0, 120, n)
    cnt[14:18] = [99, 98, 100, 0]
    # f32 values, so all three namespaces see the same numbers
    return (tp.astype(np.float32), ang.astype(np.float32), sx.astype(np.float32),
            cnt.astype(np.int32))


@pytest.mark.parametrize("name", ["paper", "reference"])
def test_python_numpy_and_jax_agree_on_random_inputs(name):
    r = R.rules(name, no_progress_steps=100) if name == "reference" else R.rules(name)
    tp, ang, sx, cnt = _inputs(4000)
    py = np.array([[float(v) for v in R.check(float(a), float(b), float(c), int(d), r)]
                   for a, b, c, d in zip(tp, ang, sx, cnt, strict=True)])
    npy = np.stack([np.asarray(v, np.float64)
                    for v in R.check(tp.astype(np.float64), ang.astype(np.float64),
                                     sx.astype(np.float64), cnt, r, xp=np)], 1)
    # JAX with the rules as arrays (as in EnvParams), jitted and vmapped
    jr = {k: jnp.asarray(getattr(r, k)) for k in ("offroad_ends", "min_progress_kmh",
                                                   "no_progress_steps")}
    jr["min_progress_kmh"] = jr["min_progress_kmh"].astype(jnp.float32)
    rules_arr = type("RulesArrays", (), jr)

    @jax.jit
    @jax.vmap
    def jcheck(a, b, c, d):
        return R.check(a, b, c, d, rules_arr, xp=jnp)

    jx = np.stack([np.asarray(v, np.float64) for v in jcheck(tp, ang, sx, cnt)], 1)
    fl = np.array([[float(v) for v in R.check_float(float(a), float(b), float(c), int(d), r)]
                   for a, b, c, d in zip(tp, ang, sx, cnt, strict=True)])
    np.testing.assert_array_equal(fl, py)  # the pool's spelling is the same function
    np.testing.assert_array_equal(py, npy)
    # f32 cos in JAX against f64 cos: only the no-progress comparison may differ, and only
    # within rounding of the threshold; elsewhere all five outputs agree
    close = np.abs(sx.astype(np.float64) * np.cos(ang.astype(np.float64))
                   - r.min_progress_kmh) < 1e-4
    close |= np.abs(np.cos(ang.astype(np.float64))) < 1e-6
    np.testing.assert_array_equal(jx[~close], py[~close])
    # every outcome is exercised
    assert py[:, 0].any() and not py[:, 0].all()
    assert py[:, 1].any() and py[:, 2].any() and py[:, 3].any()
    if name == "reference":  # off the road alone never ends a reference episode
        only_off = (py[:, 1] == 1) & (py[:, 2] == 0) & (py[:, 3] == 0)
        assert only_off.any() and not py[only_off, 0].any()
    else:
        assert (py[py[:, 1] == 1, 0] == 1).all()


def test_no_progress_count_and_disabling():
    r = R.rules("paper", no_progress_steps=3)
    count, ends = 0, []
    for _ in range(4):
        term, off, back, stuck, count = R.check(0.0, 0.0, 1.0, count, r)
        ends.append(stuck)
    assert ends == [False, False, True, True] and count == 4
    assert R.check(0.0, 0.0, 10.0, 50, r)[4] == 0  # progress resets the count
    assert not R.check(0.0, 0.0, 1.0, 10**6, R.rules("reference"))[3]  # 0 disables it


def test_barrier_is_separate_from_the_off_road_rule():
    r = R.rules("reference", barrier_track_pos=1.5)
    assert not R.past_barrier(1.49, r) and R.past_barrier(-1.51, r)
    np.testing.assert_array_equal(R.past_barrier(np.array([1.2, 1.6]), r, xp=np),
                                  [False, True])


def test_envs_keep_a_given_rules_max_steps():
    from sim_track.env import SimTrackEnv

    env = SimTrackEnv()
    p = env.default_params("aalborg", rules=R.EpisodeRules(max_steps=321))
    assert int(p.max_steps) == 321
    assert int(env.default_params("aalborg").max_steps) == 10_000
    assert int(env.default_params("aalborg", max_steps=5, rules="reference").max_steps) == 5
