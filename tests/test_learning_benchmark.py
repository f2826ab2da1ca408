"""benchmarks.learning: a tiny run writes its runs, agents and figures; --merge combines."""

import json

from benchmarks import learning


def test_tiny_run_then_merge(tmp_path):
    out = tmp_path / "a.json"
    assert learning.main(["--quick", "--variants", "steer_free_preact_brake", "--budgets",
                          "1200", "--seeds", "1", "--save-agents", "--tag", "t",
                          "--starts", "2",
                          "--out", str(out)]) == 0
    d = json.loads(out.read_text())
    (r,) = d["runs"]
    assert (r["variant"], r["hparams"], r["seed"], r["steps"]) == (
        "steer_free_preact_brake", "reference", 0, 1200)
    assert r["config"]["ou_theta"] == [0.0, 1.0, 1.0] and r["config"]["stochastic_brake"] == 0.1
    for k in ("aalborg_greedy_distance_m", "aalborg_max_kmh", "aalborg_end_kmh",
              "alpine_greedy_distance_m", "max_training_distance_m"):
        assert isinstance(r[k], float), k
    assert r["aalborg_max_kmh"] >= r["aalborg_end_kmh"] >= 0.0
    assert r["starts"] == 2 and len(r["aalborg_m_of_starts"]) == 2
    assert r["aalborg_laps_of_starts"] == sum(m >= learning.lap_m("aalborg")
                                              for m in r["aalborg_m_of_starts"])
    assert (tmp_path / "a_steer_free_preact_brake_1200.agent.msgpack").stat().st_size > 1000
    assert not (tmp_path / "a.partial.json").exists()  # removed once the whole run is written
    merged = tmp_path / "m.json"
    assert learning.main(["--merge", str(out), str(out), "--out", str(merged)]) == 0
    m = json.loads(merged.read_text())
    assert len(m["runs"]) == 2 and len(m["parts"]) == 2
    assert (tmp_path / "m.md").read_text().count("steer_free_preact_brake") == 1
    # merging a merged file keeps its parts and its curve names
    again = tmp_path / "m2.json"
    assert learning.main(["--merge", str(merged), str(out), "--out", str(again)]) == 0
    m2 = json.loads(again.read_text())
    assert len(m2["runs"]) == 3 and len(m2["parts"]) == 3
    assert set(m["curves"]) <= set(m2["curves"])


def test_the_bar_needs_a_lap_and_3000_m_of_alpine_and_the_table_counts_it():
    base = dict(impl="ddpg_jax", variant="v", hparams="reference", steps=100, tag="t")
    runs = [dict(base, seed=0, aalborg_lap_completed=True, alpine_greedy_distance_m=3000.0),
            dict(base, seed=1, aalborg_lap_completed=True, alpine_greedy_distance_m=2999.0),
            dict(base, seed=2, aalborg_lap_completed=False, alpine_greedy_distance_m=5000.0)]
    assert [learning.meets_bar(r) for r in runs] == [True, False, False]
    row = learning.summary_markdown(runs).splitlines()[2]
    assert "| 1 / 3 |" in row and row.startswith("| t |")
    other = [dict(r, tag="u") for r in runs]  # another tag: its own row
    assert len(learning.summary_markdown(runs + other).splitlines()) == 4


def test_the_bar_uses_the_paper_rules_figures_where_a_run_has_them():
    base = dict(impl="ddpg_jax", variant="v", hparams="reference", steps=100, seed=0,
                aalborg_lap_completed=True, alpine_greedy_distance_m=5000.0)
    # a lap under the variant's own rules (over the verge) that the paper's rules end early
    assert not learning.meets_bar(dict(base, paper_rules_aalborg_lap_completed=False,
                                       paper_rules_alpine_distance_m=5000.0))
    assert not learning.meets_bar(dict(base, paper_rules_aalborg_lap_completed=True,
                                       paper_rules_alpine_distance_m=2000.0))
    assert learning.meets_bar(dict(base, aalborg_lap_completed=False,
                                   paper_rules_aalborg_lap_completed=True,
                                   paper_rules_alpine_distance_m=3000.0))
