"""The rank check's pieces: the drawn sets, the correlation, the table (no training here)."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.rank_check import draw_sets, markdown, rank_correlation
from ddpg_jax import REFERENCE_HP
from woa_jax.experiment.hparams import search_space


def test_sets_start_with_the_reference_and_stay_in_the_space():
    vals = draw_sets(6, seed=3)
    assert all(len(v) == 6 for v in vals.values())
    assert {n: v[0] for n, v in vals.items()} == pytest.approx(REFERENCE_HP)
    space = search_space("wide")
    for n, dim in space.dims.items():
        assert np.all((vals[n][1:] >= dim.lo) & (vals[n][1:] <= dim.hi)), n
    again, other = draw_sets(6, seed=3), draw_sets(6, seed=4)
    assert all(np.array_equal(vals[n], again[n]) for n in vals)
    assert not np.array_equal(vals["actor_lr"], other["actor_lr"])
    with pytest.raises(SystemExit, match="--sets"):
        draw_sets(1, seed=0)


def test_rank_correlation():
    a = np.array([1.0, 2.0, 3.0, 4.0, 5.0])
    assert rank_correlation(a, a ** 3)["spearman_rho"] == pytest.approx(1.0)
    assert rank_correlation(a, -a)["spearman_rho"] == pytest.approx(-1.0)
    # one swap of neighbours among five: 1 - 6 * 2 / (5 * 24)
    r = rank_correlation(a, np.array([2.0, 1.0, 3.0, 4.0, 5.0]))
    assert r["spearman_rho"] == pytest.approx(0.9)
    assert 0.0 < r["p_value"] < 0.1
    assert rank_correlation(a, np.ones(5)) == {"spearman_rho": None, "p_value": None}


def test_table_ranks_each_backend_by_fitness():
    vals = draw_sets(3, seed=0)
    fit = {"jaxsim": np.array([10.0, 30.0, 20.0]), "torcs": np.array([5.0, 1.0, 9.0])}
    md = markdown(vals, fit, rank_correlation(fit["jaxsim"], fit["torcs"]))
    rows = [ln for ln in md.splitlines() if ln.startswith("| ")][1:]
    assert rows[0].startswith("| reference") and rows[0].endswith("10 (3) | 5 (2) |")
    assert rows[1].endswith("30 (1) | 1 (3) |")
    assert "Spearman's rho between backends: -0.500" in md


def test_the_car_and_rule_options_reach_both_backends(monkeypatch, tmp_path):
    import json

    from benchmarks import rank_check

    seen = []

    def fake(backend, values, steps, seed, work, car):
        seen.append((backend, steps, car))
        return np.arange(len(values["gamma"]), dtype=np.float64), 0.0

    monkeypatch.setattr(rank_check, "backend_fitness", fake)
    out = tmp_path / "r.json"
    assert rank_check.main(["--walls", "--no-progress-steps", "100", "--steps", "500",
                            "--out", str(out)]) == 0
    car = {"jax_car": "kinematic", "gear_down_margin_kmh": 0.0, "walls": True,
           "no_progress_steps": 100}
    assert seen == [("jaxsim", 500, car), ("torcs", 500, car)]
    assert json.loads(out.read_text())["car"] == car
