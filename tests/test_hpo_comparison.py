"""benchmarks.hpo_comparison --quick end to end: equal budgets, shared iteration 0, outputs."""

import json

import numpy as np
import pytest

from benchmarks import hpo_comparison
from woa_jax.experiment.config import ConfigError


@pytest.mark.slow
def test_quick_comparison(tmp_path):
    out = tmp_path / "cmp.json"
    assert hpo_comparison.main(["--quick", "--no-progress", "--out", str(out),
                                "--work-dir", str(tmp_path / "work")]) == 0
    r = json.loads(out.read_text())
    assert r["optimizers"] == ["woa", "random", "pso", "tpe"] and r["seeds"] == [0, 1]
    runs = {(x["optimizer"], x["seed"]): x for x in r["runs"]}
    assert len(runs) == 8
    for (o, s), x in runs.items():
        f = np.asarray(x["fitness"])
        assert f.shape == (3, 4), o  # n_iterations x n_whales: the same budget for all
        np.testing.assert_array_equal(f[0], np.asarray(runs["woa", s]["fitness"])[0])
        assert np.all(np.diff(x["best_so_far"]) >= 0)
        assert x["best_fitness"] == pytest.approx(np.nanmax(f))
        assert x["reference_validation_reward"] == runs["woa", s]["reference_validation_reward"]
    for o in ("random", "pso", "tpe"):
        p = r["summary"][o]["woa_vs_this"]["validation"]["test"]["p_value"]
        assert 0.0 <= p <= 1.0
    assert out.with_suffix(".png").stat().st_size > 0
    assert "| tpe |" in out.with_suffix(".md").read_text()
    # a rerun resumes from the work dir's cache: the same runs, without training again
    again = tmp_path / "again.json"
    hpo_comparison.main(["--quick", "--no-progress", "--out", str(again),
                         "--work-dir", str(tmp_path / "work")])
    def results(runs):  # each run without its (timed) overhead
        return [{k: v for k, v in x.items() if k != "overhead_s"} for x in runs]

    assert results(json.loads(again.read_text())["runs"]) == results(r["runs"])
    assert json.loads(again.read_text())["timing"] == r["timing"]  # no training time added
    with pytest.raises(ConfigError, match="differs"):  # another budget, same cache: refused
        hpo_comparison.main(["--quick", "--preset", "smoke", "--no-progress", "--out",
                             str(again), "--work-dir", str(tmp_path / "work")])
