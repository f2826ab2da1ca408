"""The robust greedy figure: K starts past the line, each driven, counted per start."""

import json

import numpy as np

from benchmarks import greedy_starts, learning
from ddpg_jax.checkpoint import load_agent

AGENT = learning.RESULTS / "agents" / "learning_steercar_sfpb_pedal_275k.agent.msgpack"


def test_starts_are_past_the_line_and_offset_zero_is_the_line_rollout():
    assert learning.start_offsets(4) == [0.0, 2.0, 4.0, 6.0]
    ag = load_agent(AGENT)
    one = learning.greedy(ag.actor, ag.config, "aalborg", {}, 400)
    k = learning.greedy(ag.actor, ag.config, "aalborg", {}, 400, [0.0, 2.0, 4.0])
    assert k["distance_m"].shape == (3, 3)
    np.testing.assert_allclose(k["distance_m"][:, 0], one["distance_m"], atol=0.5)
    # a start 4 m down the road is another episode: not the same metres, but the same policy
    assert not np.allclose(k["distance_m"][:, 2], k["distance_m"][:, 0], atol=1e-3)


def test_counts_match_the_metres_and_the_table(tmp_path):
    out = tmp_path / "g.json"
    assert greedy_starts.main([str(AGENT), "--starts", "2", "--max-steps", "300",
                               "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    assert d["starts"] == 2 and len(d["agents"]) == 3
    for r in d["agents"]:
        assert len(r["aalborg_m_of_starts"]) == len(r["alpine_m_of_starts"]) == 2
        # 300 steps (6 s) cannot lap 2.6 km or drive 3 km
        assert r["aalborg_laps_of_starts"] == 0 and r["alpine_3000m_of_starts"] == 0
        assert 0 < max(r["aalborg_m_of_starts"]) < 400
    assert (tmp_path / "g.md").read_text().count(" 0 / 2 ") == 6


def test_arrival_speed_drives_each_speed_and_ranks_q_against_the_return(tmp_path):
    from benchmarks import arrival_speed

    assert arrival_speed.spearman(np.array([1.0, 2.0, 3.0]), np.array([10.0, 30.0, 20.0])) \
        == 0.5
    out = tmp_path / "a.json"
    assert arrival_speed.main([str(AGENT), "--quick", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["agents"]
    assert len(rows) == 3 and all(r["speeds_kmh"] == [40, 80, 120] for r in rows)
    for r in rows:
        assert len(r["q"]) == len(r["return"]) == len(r["metres"]) == 3
        assert r["q_best_kmh"] in (40, 80, 120) and -1.0 <= r["spearman_q_return"] <= 1.0
    # on today's car (issue 13's refit of 2026-12-21: stronger part throttle) whale 0, which
    # never brakes, leaves the road at the first corner (~60 m ahead) from every speed;
    # whale 2 brakes and gets round from all three
    assert max(rows[0]["metres"]) < 100 < 150 < min(rows[2]["metres"])


def test_arrival_summary_counts_the_whales_that_prefer_leaving_the_road():
    from benchmarks.arrival_speed import summary

    base = {"speeds_kmh": [40, 80, 120]}
    rows = [dict(base, metres=[300, 250, 60], return_best_kmh=120, q_best_kmh=80,
                 spearman_q_return=0.5),  # mixed: return prefers the crash, Q does not
            dict(base, metres=[300, 60, 60], return_best_kmh=40, q_best_kmh=120,
                 spearman_q_return=-0.5),  # mixed: Q prefers the crash
            dict(base, metres=[60, 60, 60], return_best_kmh=120, q_best_kmh=120,
                 spearman_q_return=1.0)]  # never round: not counted
    s = summary(rows)
    assert (s["whales"], s["mixed_whales"], s["return_best_off_road"],
            s["q_best_off_road"], s["median_spearman"]) == (3, 2, 1, 1, 0.5)
