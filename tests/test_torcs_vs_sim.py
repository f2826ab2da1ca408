"""Real TORCS vs the JAX car (sim_track) at the start pose: same units and signs.

Tolerances (observation units) and the differences that remain, on Aalborg, where TORCS
puts the car on the start line and on the axis as the JAX car:
- TORCS' car has settled on its suspension by t = 0.02 s: heading 0.003 rad left of the
  axis, 3 mm off it, wheels spinning at a few rad/s; the JAX car is exact (0, 0, 0).
- Rangefinders: single rays differ by up to ~8 % (a heading error of 0.003 rad moves the
  hit point of a grazing ray by metres); the mean of each mirrored pair cancels that to
  first order and agrees within 1 % for rays shorter than 130 m.
- rpm at idle: TORCS 942 (SCR units: engine rad/s x 10), the JAX car 1000.
On Alpine-1 the track file forces a two-row grid 4 m before the line with pole on the left,
so TORCS starts 2 m left of the axis (trackPos 0.33): not compared here.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from sim_track import obs as sobs
from sim_track.env import SimTrackEnv
from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge.pool import EpisodeRules, TorcsPool, raw_obs

pytestmark = torcs_marks(120)


@pytest.fixture(scope="module")
def start_obs():
    env = SimTrackEnv()
    o_jax, _ = env.reset(jax.random.key(0), env.default_params(track="aalborg"))
    pool = TorcsPool(1, prelaunch=False)
    try:
        o_torcs = raw_obs(pool.reset("aalborg", EpisodeRules()))[0]
    finally:
        pool.close()
    return np.asarray(o_jax, np.float64), o_torcs.astype(np.float64)


def test_scalars_agree(start_obs):
    j, t = start_obs
    assert abs(t[0] - j[0]) < 0.002  # angle / pi
    assert abs(t[20] - j[20]) < 0.005  # trackPos
    np.testing.assert_allclose(t[sobs.SPEED], j[sobs.SPEED], atol=0.002)  # km/h / 300
    np.testing.assert_allclose(t[sobs.WHEEL_SPIN], j[sobs.WHEEL_SPIN], atol=0.06)
    assert abs(t[28] - j[28]) < 0.01  # rpm / 10000


def test_rangefinders_agree(start_obs):
    j, t = start_obs
    jt, tt = j[sobs.TRACK] * 200, t[sobs.TRACK] * 200
    near = jt < 50
    np.testing.assert_allclose(tt[near], jt[near], rtol=0.08)
    pair_t = (tt + tt[::-1]) / 2
    pair_j = (jt + jt[::-1]) / 2
    short = jt < 130
    np.testing.assert_allclose(pair_t[short], pair_j[short], rtol=0.01)


def test_signs_follow_the_project_convention(start_obs):
    """+ angles to the left (sim_track) although SCR counts rangefinders + to the right."""
    _, t = start_obs
    tt = t[sobs.TRACK] * 200
    angle, track_pos = t[0] * np.pi, t[20]
    # TORCS' own car: heading left of the axis (angle = tangent - yaw < 0), a bit left of it
    assert angle < 0 and track_pos > 0
    # so its left rays (+ angles, the second half) are the shorter of each mirrored pair
    assert tt[18] < tt[0]  # +/-45 deg: the car is nearer the left edge
    assert tt[12] < tt[6]  # +/-1.7 deg: grazing rays, pointing left hits the edge sooner


def test_cornering_limit_and_path_difference_helpers():
    from benchmarks.sim_vs_torcs import _limit, _max_pos, _rms_pos_diff

    # the limit is the last speed before the first run that left the road (or had no data)
    assert _limit([50.0, 60.0, 70.0], [0.5, 0.9, 1.2]) == 60.0
    assert _limit([50.0, 60.0, 70.0], [0.5, None, 0.8]) == 50.0
    assert _limit([50.0, 60.0], [1.1, 0.5]) is None
    d = np.array([100.0, 160.0, 200.0, 260.0, 320.0])
    p = np.array([0.9, -0.4, 0.7, 0.2, 1.5])
    assert _max_pos(d, p, 150.0, 300.0) == pytest.approx(0.7)
    assert _max_pos(d, p, 400.0, 500.0) is None
    # TORCS's off-road sample (|p| >= 1) and the one before 150 m are left out
    jd = np.array([0.0, 400.0])
    jp = np.array([0.0, 0.4])  # interpolated: 0.16 / 0.2 / 0.26 at 160 / 200 / 260 m
    want = np.sqrt(np.mean(np.square([0.16 + 0.4, 0.2 - 0.7, 0.26 - 0.2])))
    assert _rms_pos_diff(d, p, jd, jp) == pytest.approx(want)


def test_worst_trace_error_and_an_empty_rolling_grid():
    from benchmarks.sim_vs_torcs import rolling_fit, worst_trace_error

    tt = np.array([0.0, 1.0, 2.0])
    tv = np.array([0.0, 100.0, 100.0])
    jt = np.array([0.0, 2.0])
    jv = np.array([0.0, 90.0])  # 22.5 at 0.5 s (TORCS 50), 45 at 1 s (100), 67.5 at 1.5 s
    # relative to max(TORCS, 20 km/h); the worst sample is 1 s: |45 - 100| / 100
    assert worst_trace_error(tt, tv, jt, jv, 2.0) == pytest.approx(0.55)
    assert worst_trace_error(tt, tv, jt, jv, 0.5) == pytest.approx(27.5 / 50)
    assert rolling_fit([]) == []  # no grid: no TORCS runs


def test_transfer_ratio_metric():
    from benchmarks.sim_vs_torcs import transfer_ratio_metric

    ok = transfer_ratio_metric("x", torcs_m=850.0, jax_m=1000.0)
    assert ok["ok"] and ok["rel_error"] == pytest.approx(0.15)
    assert not transfer_ratio_metric("x", torcs_m=790.0, jax_m=1000.0)["ok"]
    farther = transfer_ratio_metric("x", torcs_m=5101.0, jax_m=4355.0)
    assert farther["ok"] and farther["rel_error"] == 0.0
    assert not transfer_ratio_metric("x", torcs_m=10.0, jax_m=0.0)["ok"]


def test_hysteresis_gear_policy_keeps_its_last_gear():
    from benchmarks.sim_vs_torcs import _hysteresis_gear

    gear = _hysteresis_gear(3.0)
    speeds = (10.0, 51.0, 48.0, 47.5, 46.9, 81.0, 78.0, 120.0, 30.0)
    assert [gear({"speedX": [v]}) for v in speeds] == [1, 2, 2, 2, 1, 3, 3, 4, 1]
    plain = _hysteresis_gear(0.0)
    assert [plain({"speedX": [v]}) for v in speeds] == [1, 2, 1, 1, 1, 3, 2, 4, 1]


@pytest.fixture(scope="module")
def weaving_rows():
    from benchmarks.sim_vs_torcs import weaving

    return weaving(quick=True)[0]


def test_the_scrub_car_weaves_as_real_torcs_does(weaving_rows):
    """A steer square wave at accel 0.9 (the trained agents' bang-bang steering): with the
    tyre scrub the JAX car's speed after 11.5 s is within 10 % of TORCS's on every wave and
    closer than the default car's; without the wave both cars agree."""
    rows = {r["name"]: r for r in weaving_rows}
    scrub = [r for n, r in rows.items() if n.endswith("(JAX car with tyre slip)")]
    plain = [r for n, r in rows.items() if n.endswith("(default JAX car)")]
    assert len(scrub) == len(plain) == 5
    assert all(r["ok"] for r in scrub)
    assert plain[0]["ok"] and plain[0]["name"].startswith("no weaving")
    for s, p in zip(scrub[1:], plain[1:], strict=True):
        assert s["torcs"] == p["torcs"] and s["rel_error"] < p["rel_error"]


def test_the_dynamic_car_weaves_as_real_torcs_does(weaving_rows):
    """The dynamic bicycle (TORCS's own tyre and inertia constants, nothing fitted): the
    same steer square waves leave it within 10 % of TORCS's speed on every wave."""
    rows = [r for r in weaving_rows if r["name"].endswith("(JAX car with the dynamic bicycle)")]
    assert len(rows) == 5 and all(r["ok"] for r in rows), rows
    assert rows[-1]["torcs"] < 0.8 * rows[0]["torcs"]  # the widest wave costs TORCS > 20 %


def test_the_jax_car_is_held_at_torcs_walls_where_torcs_holds_it():
    """Pressed to Aalborg's walls at 50 km/h (real TORCS; the JAX car with walls): along the
    right wall held at TORCS's trackPos (median within 5 %: TORCS's walls from the track
    XML); on the left both cars stop where the first hairpin's exit closes its wall across
    their path (within 5 %)."""
    from benchmarks.sim_vs_torcs import walls

    rows = {r["name"]: r for r in walls(quick=True)}
    name = "walls, Aalborg right, pressed at 50 km/h"
    held = rows[f"{name}: median |trackPos| off the road"]
    assert held["ok"] and held["torcs"] > 1.05 and held["median_abs_diff"] < 0.05, held
    stop = rows["walls, Aalborg left, pressed at 50 km/h: where the car first stops at a wall"]
    assert stop["ok"] and 180.0 < stop["torcs"] < 230.0, stop
