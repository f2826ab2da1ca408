"""Real TORCS: benchmarks.agent_transfer drives a saved agent on both backends."""

from __future__ import annotations

import json

import pytest

from benchmarks import agent_transfer, learning
from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401

pytestmark = torcs_marks(600)

AGENT = (learning.RESULTS / "agents"
         / "learning_nets64_steer_free_preact_brake_300k.agent.msgpack")


def test_a_saved_agent_drives_in_both_backends(tmp_path):
    out = tmp_path / "t.json"
    assert agent_transfer.main([str(AGENT), "--max-steps", "300", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["agents"]
    assert [r["whale"] for r in rows] == [0, 1, 2]
    for r in rows:
        for k in ("jaxsim_aalborg", "torcs_aalborg", "jaxsim_alpine", "torcs_alpine"):
            assert 0.0 <= r[f"{k}_distance_m"] < 300 * 0.02 * 120 / 3.6 + 1, (k, r)
            assert r[f"{k}_lap"] is False  # 300 steps cannot lap
    # whale 0 drives off the line in both (its JAX-car greedy run is the benchmark's)
    assert rows[0]["jaxsim_alpine_distance_m"] > 50 and rows[0]["torcs_alpine_distance_m"] > 50
    assert "| learning_nets64" in (tmp_path / "t.md").read_text()


def test_missing_agent_file_is_named(tmp_path):
    with pytest.raises(SystemExit, match="agent file not found: .*nope"):
        agent_transfer.main([str(tmp_path / "nope.agent.msgpack")])


def test_agents_are_driven_with_the_gearbox_they_trained_with(tmp_path):
    hyst = learning.RESULTS / "agents" / "learning_gear3_sfpb_ref_rules_buf300k_300k.agent.msgpack"
    out = tmp_path / "g.json"
    assert agent_transfer.main([str(hyst), "--max-steps", "100", "--out", str(out)]) == 0
    assert [r["env"] for r in json.loads(out.read_text())["agents"]] == \
        [{"gear_down_margin_kmh": 3.0}] * 3
    assert agent_transfer.main([str(hyst), "--max-steps", "100", "--gear-down-margin", "0",
                                "--out", str(out)]) == 0
    assert [r["env"] for r in json.loads(out.read_text())["agents"]] == [{}] * 3


def test_an_agent_trained_with_tyre_slip_drives_on_both_backends(tmp_path):
    """The JAX car's own options (tyre slip) reach the JAX car and not TORCS."""
    slip = learning.RESULTS / "agents" / "learning_slip3_sfpb_ref_rules_buf300k_300k.agent.msgpack"
    out = tmp_path / "s.json"
    assert agent_transfer.main([str(slip), "--max-steps", "100", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["agents"]
    assert [r["env"] for r in rows] == [{"gear_down_margin_kmh": 3.0, "tyre_slip": True}] * 3
    assert all(r["torcs_alpine_distance_m"] > 0 for r in rows)
    assert learning.torcs_options(rows[0]["env"]) == {"gear_down_margin_kmh": 3.0}


def test_the_summary_counts_laps_and_the_80_percent_bar():
    def row(ja, ta, jb, tb):
        return {"jaxsim_aalborg_distance_m": ja, "torcs_aalborg_distance_m": ta,
                "jaxsim_aalborg_lap": ja > 2587, "torcs_aalborg_lap": ta > 2587,
                "jaxsim_alpine_distance_m": jb, "torcs_alpine_distance_m": tb,
                "jaxsim_alpine_lap": False, "torcs_alpine_lap": False}

    s = agent_transfer.summary([row(3000, 3100, 100, 70), row(3000, 500, 100, 90),
                                row(200, 190, 0, 0)])
    assert s["aalborg"] == {"whales": 3, "laps_jaxsim": 2, "laps_torcs": 1,
                            "torcs_at_least_80pct": 2, "median_torcs_over_jaxsim": 0.95,
                            "median_torcs_m": 500.0}
    assert s["alpine"]["torcs_at_least_80pct"] == 2 and s["alpine"]["laps_torcs"] == 0
    assert "| aalborg | 3 | 2 | 1 | 2 | 0.95 | 500 |" in agent_transfer.summary_markdown(s)


def test_an_agent_trained_on_the_dynamic_car_gets_past_aalborgs_first_corners_in_torcs(tmp_path):
    """The dynamic bicycle reaches the JAX car and not TORCS; an agent trained on it
    (sim_vs_torcs's DYN_AGENT: it laps Aalborg in both backends over 10,000 steps) drives
    past corner 3 (~490 m, where the agents trained on the kinematic cars spin in TORCS) in
    2,000 greedy steps, in TORCS at least 80 % of its distance on the JAX car."""
    from benchmarks.sim_vs_torcs import DYN_AGENT, DYN_AGENT_WHALE

    out = tmp_path / "d.json"
    assert agent_transfer.main([str(DYN_AGENT), "--max-steps", "2000", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["agents"]
    assert rows[0]["env"] == {"dynamic": True, "gear_down_margin_kmh": 3.0}
    assert learning.torcs_options(rows[0]["env"]) == {"gear_down_margin_kmh": 3.0}
    r = rows[DYN_AGENT_WHALE]
    assert r["jaxsim_aalborg_distance_m"] > 600.0 and r["torcs_aalborg_distance_m"] > 600.0
    assert r["torcs_aalborg_distance_m"] >= 0.8 * r["jaxsim_aalborg_distance_m"]
