"""woa_jax.experiment.reporting (report, plots) on a synthetic result with known answers
(no training)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from ddpg_jax import REFERENCE_HP
from woa_jax.experiment import config, records, stats
from woa_jax.experiment.hparams import search_space
from woa_jax.experiment.reporting import plots, report


def _validation(rng, k, scale):
    r = rng.normal(scale, 10.0, k)
    s = rng.integers(50, 500, k)
    return {"episode_reward": r.tolist(), "episode_steps": s.tolist(),
            "episode_distance": (s * 0.7).tolist(), "mean_reward_per_step": (r / s).tolist()}


def _record(it, w, hp, fitness, n_ep=12):
    return {"iteration": it, "whale": w, "eval_id": f"e{it}", "hparams": hp,
            "fitness": fitness, "status": "ok" if np.isfinite(fitness) else "diverged",
            "episodes": n_ep, "env_steps": 100 * n_ep, "updates": 90 * n_ep,
            "episode_reward": list(np.linspace(0, np.nan_to_num(fitness, neginf=0) / n_ep, n_ep)),
            "episode_steps": [100] * n_ep, "episode_distance": [50.0] * n_ep,
            "episode_critic_loss": [1.0] * n_ep, "episode_actor_loss": [-1.0] * n_ep}


@pytest.fixture
def result():
    rng = np.random.default_rng(0)
    space = search_space("wide")
    recs = []
    for it in range(3):
        for w in range(3):
            hp = {"actor_lr": 1e-4 * (w + 1), "critic_lr": 1e-3, "gamma": 0.95 + 0.01 * it,
                  "tau": 1e-3, "batch_size": 32 * (w + 1)}
            fit = float(10 * it + w) if (it, w) != (1, 1) else float("-inf")
            recs.append(_record(it, w, hp, fit))
    best = recs[-1]
    search = records.search_summary(None, recs, space)
    runs = lambda scale, s0: [  # noqa: E731
        {"seed": s, "lane": s0 + s, "train": _record(-1, s0 + s, best["hparams"], 5.0),
         "validation": _validation(rng, 4, scale)} for s in range(2)]
    final = {"optimised": {"hparams": best["hparams"], "runs": runs(100.0, 0)},
             "reference": {"hparams": dict(REFERENCE_HP), "runs": runs(50.0, 2)}}
    cfg = config.resolve("smoke")
    return {"config": cfg.to_dict(), "search": search, "records": recs, "final": final,
            "seeds": records.seeds_info(cfg), "timing": {"total_s": 1.0},
            "machine": {"cpu count": "2"}, "command": "python -m woa_jax.run --preset smoke"}


def test_search_summary_picks_best_finite_whale(result):
    s = result["search"]
    assert (s["best_iteration"], s["best_whale"]) == (2, 2)
    assert s["best_values"]["batch_size"] == 96
    assert [it["best_so_far"] for it in s["iterations"]] == [2.0, 12.0, 22.0]
    assert s["iterations"][1]["fitness"][1] == float("-inf")


def test_table6_is_max_min_over_all_validation_runs(result):
    header, rows = report.table6(result)
    opt = [r for r in rows if r[0] == "optimised"][0]
    runs = result["final"]["optimised"]["runs"]
    rew = np.concatenate([r["validation"]["episode_reward"] for r in runs])
    gain = np.concatenate([r["validation"]["mean_reward_per_step"] for r in runs])
    dist = np.concatenate([r["validation"]["episode_distance"] for r in runs])
    col = {h: i for i, h in enumerate(header)}
    assert opt[col["runs"]] == 8
    assert opt[col["Max total rewards"]] == pytest.approx(rew.max())
    assert opt[col["Min total rewards"]] == pytest.approx(rew.min())
    assert opt[col["Max mean gain"]] == pytest.approx(gain.max())
    assert opt[col["Min travel distance (m)"]] == pytest.approx(dist.min())
    assert opt[col["Mean total rewards"]] == pytest.approx(rew.mean())


def test_table5_reference_and_optimised(result):
    header, rows = report.table5(result)
    by = {r[0]: r for r in rows}
    assert by["Batch size"][1] == 64 and by["Batch size"][2] == 96
    assert by["γ"][1] == 0.99 and by["γ"][2] == pytest.approx(0.97)
    assert by["α_actor"][3] == "[1e-5, 0.01]"


def test_write_report_files(result, tmp_path):
    report.write_report(tmp_path, result)
    for name in ("table5.md", "table5.csv", "table6.md", "table6.csv", "whales.json",
                 "whales.csv", "report.md"):
        assert (tmp_path / name).stat().st_size > 0, name
    rows = list(csv.DictReader((tmp_path / "table6.csv").open()))
    assert [r["Hyperparameter set"] for r in rows] == ["reference", "optimised"]
    whales = json.loads((tmp_path / "whales.json").read_text())
    assert len(whales) == 9 and whales[4]["status"] == "diverged"
    wcsv = list(csv.DictReader((tmp_path / "whales.csv").open()))
    assert wcsv[4]["fitness"] == "-inf" and wcsv[8]["batch_size"] == "96"
    text = (tmp_path / "report.md").read_text()
    assert "| optimised | 8 |" in text and "python -m woa_jax.run --preset smoke" in text
    # optimised mean 100 vs reference 50 in this synthetic result, 2 seeds each
    assert "The mean of optimised is higher than that of reference" in text
    assert "With 2 vs 2 training seeds no result could be significant" in text
    assert "No significance test is made" not in text
    assert "search-range problem" not in text


def test_report_statistics_agree_with_stats_compare(result, tmp_path):
    report.write_report(tmp_path, result)
    per_seed = {w: [float(np.mean(r["validation"]["episode_reward"]))
                    for r in result["final"][w]["runs"]] for w in report.SETS}
    want = stats.compare("optimised", per_seed["optimised"], "reference",
                         per_seed["reference"], unit="training seed")
    got = json.loads((tmp_path / "stats.json").read_text())
    for w in report.SETS:
        assert got["per_seed"][w] == pytest.approx(per_seed[w])
    assert got["sentence"] == want["sentence"] == report.verdict(result)
    assert got["test"]["p_value"] == pytest.approx(want["test"]["p_value"])
    assert got["a"]["mean"] == pytest.approx(np.mean(per_seed["optimised"]))
    assert (got["a"]["lo"], got["a"]["hi"]) == pytest.approx((want["a"]["lo"], want["a"]["hi"]))
    text = (tmp_path / "report.md").read_text()
    section = text.split("## Optimised vs reference: statistics\n", 1)[1].split("\n## ", 1)[0]
    assert want["sentence"] in section
    b = want["b"]
    row = (f"| reference | 2 | {report.fmt(b['mean'])} | "
           f"[{report.fmt(b['lo'])}, {report.fmt(b['hi'])}] | "
           + ", ".join(report.fmt(v) for v in per_seed["reference"]) + " |")
    assert row in section


def test_at_bound_warning_in_report(result, tmp_path):
    result["search"]["at_bound"]["gamma"] = True
    report.write_report(tmp_path, result)
    text = (tmp_path / "report.md").read_text()
    assert "search-range problem" in text and "gamma" in text
    assert "| γ | 0.99 | 0.97 | [0.9, 0.999] | yes |" in text


def test_figures_are_non_empty_pngs(result, tmp_path):
    paths = plots.write_figures(tmp_path, result)
    assert len(paths) == 5
    for p in paths:
        data = p.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5_000, p.name


def test_fmt():
    assert report.fmt(1e-4) == "1e-4"
    assert report.fmt(4.6e-3) == "4.6e-3"
    assert report.fmt(1.2345e6) == "1.23e6"
    assert report.fmt(64) == "64"
    assert report.fmt(0.99) == "0.99"
    assert report.fmt(float("-inf")) == "-inf"


def test_driving_section_states_metres_and_laps(result):
    track = result["config"]["val_track"]
    result["track_lengths_m"] = {track: 1000.0}
    result["final"]["optimised"]["runs"][0]["validation"]["episode_distance"] = [10.0, 1500.0]
    text = report.driving_markdown(result)
    assert "1,500 m (1.50 laps)" in text
    assert f"At least one agent completed a lap of {track}." in text
    for r in result["final"]["optimised"]["runs"]:
        r["validation"]["episode_distance"] = [10.0, 420.0]
    text = report.driving_markdown(result)
    assert f"No agent completed a lap of {track} (the longest episode: 420 m)" in text
    assert "learned to drive" not in report.report_markdown(result, *report.table5(result),
                                                            *report.table6(result))


def test_driving_section_on_the_training_track(result):
    """The greedy episode from the training track's start line gets its own section."""
    cfg = result["config"]
    result["track_lengths_m"] = {cfg["val_track"]: 1000.0, cfg["train_track"]: 2000.0}
    for w in report.SETS:
        for r in result["final"][w]["runs"]:
            r["train_track_drive"] = {"episode_distance": [150.0]}
    result["final"]["reference"]["runs"][-1]["train_track_drive"] = {"episode_distance": [2100.0]}
    text = report.driving_markdown(result)
    head = text.index("## Driving: greedy on " + cfg["train_track"])
    assert head < text.index("## Driving: greedy on " + cfg["val_track"])
    assert "2,100 m (1.05 laps)" in text
    assert f"At least one agent completed a lap of {cfg['train_track']}." in text


def test_bound_share_of_the_search_in_report(result, tmp_path):
    """Constructed records: 2 of 4 gammas at the lower bound, 1 batch size at the upper."""
    space = search_space("wide")
    hps = [{**REFERENCE_HP, "gamma": g, "batch_size": b}
           for g, b in ((0.9, 64), (0.9005, 64), (0.95, 512), (0.99, 100))]
    recs = [_record(0, w, hp, float(w)) for w, hp in enumerate(hps)]
    share = records.search_summary(None, recs, space)["bound_share"]
    assert share["gamma"] == {"lower": 0.5, "upper": 0.0}
    assert share["batch_size"] == {"lower": 0.0, "upper": 0.25}
    assert share["actor_lr"] == {"lower": 0.0, "upper": 0.0}
    result["search"]["bound_share"] = share
    result["search"]["n_evaluations"] = 4
    text = report.report_markdown(result, *report.table5(result), *report.table6(result))
    assert "Share of the search's 4 evaluated points within 1 % of a bound" in text
    assert "| γ | 50 % | 0 % |" in text and "| Batch size | 0 % | 25 % |" in text
    del result["search"]["bound_share"]  # results written before the share: no section
    assert "evaluated points within" not in report.report_markdown(
        result, *report.table5(result), *report.table6(result))


def test_fig7_shows_the_reference_where_both_sets_score_the_same(result, tmp_path,
                                                                  monkeypatch):
    """Both sets at the step cap: the reference's mean line is drawn on top, dashed with
    hollow markers, so it stays visible over the optimised one."""
    drawn = []
    real_save = plots._save
    monkeypatch.setattr(plots, "_save", lambda fig, path: (drawn.append(fig.axes),
                                                           real_save(fig, path)))
    plots.fig7(result, tmp_path)
    steps_ax = drawn[0][1]
    means = {ln.get_label().split(" ")[0]: ln for ln in steps_ax.get_lines()
             if "mean of" in ln.get_label()}
    opt, ref = means["optimised"], means["reference"]
    assert ref.get_zorder() > opt.get_zorder()
    assert (ref.get_linestyle(), ref.get_marker()) != (opt.get_linestyle(), opt.get_marker())
    assert ref.get_markerfacecolor() == "none"


def test_importing_the_plotting_modules_leaves_matplotlibs_backend_alone(tmp_path):
    """The figures use matplotlib's object API (Figure + savefig): importing plots or
    sim_track.render must not switch a notebook's backend (it was matplotlib.use("Agg"))."""
    import os
    import subprocess
    import sys

    code = ("import matplotlib\n"
            "before = matplotlib.rcParams._get_backend_or_none()\n"
            "import woa_jax.experiment.reporting.plots, sim_track.render\n"
            "from sim_track.render import render\n"
            "from sim_track.tracks import load_track\n"
            f"render(load_track('aalborg'), {str(tmp_path / 'track.png')!r})\n"
            "print(before, matplotlib.rcParams._get_backend_or_none())\n")
    env = {**os.environ, "MPLBACKEND": "svg"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, timeout=120, check=True).stdout.split()
    assert out == ["svg", "svg"]
    assert (tmp_path / "track.png").read_bytes()[:4] == b"\x89PNG"  # Agg draws it all the same
