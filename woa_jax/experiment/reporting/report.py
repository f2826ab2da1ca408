"""The run directory's tables and report: paper Tables 5 and 6 (Markdown + CSV), whale
records (JSON + CSV), the optimised-vs-reference statistics (`stats.json`) and `report.md`,
all computed from the run's `result.json` dict."""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.config import HP_NAMES, REFERENCE_HP
from woa_jax.experiment import stats
from woa_jax.experiment.hparams import HP_LABELS
from woa_jax.experiment.runstore import atomic_write_bytes, atomic_write_json

SETS = ("reference", "optimised")


def fmt(v: Any) -> str:
    """A number as the paper writes it (ints plain, small floats in e-notation)."""
    if isinstance(v, str):
        return v
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | np.integer):
        return str(int(v))
    v = float(v)
    if not math.isfinite(v):
        return str(v)
    if v != 0 and (abs(v) < 1e-2 or abs(v) >= 1e5):
        mant, exp = f"{v:.2e}".split("e")
        mant = mant.rstrip("0").rstrip(".")
        return f"{mant}e{int(exp)}"
    return f"{v:.4g}"


def markdown_table(header: list[str], rows: list[list[Any]]) -> str:
    """A GitHub-flavoured Markdown table."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(fmt(c) for c in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def csv_text(header: list[str], rows: list[list[Any]]) -> str:
    """CSV with full-precision numbers."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for row in rows:
        w.writerow([repr(float(c)) if isinstance(c, float) else c for c in row])
    return buf.getvalue()


def table5(result: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """Paper Table 5: reference vs optimised hyperparameters, with the search range."""
    best = result["search"]["best_values"]
    bounds = result["search"].get("bounds", {})
    at_bound = result["search"].get("at_bound", {})
    header = ["hyperparameter", "Reference value", "Optimized value", "search range", "at bound"]
    rows = []
    for n in HP_NAMES:
        lo_hi = bounds.get(n)
        rng = f"[{fmt(lo_hi[0])}, {fmt(lo_hi[1])}]" if lo_hi else ""
        opt = int(best[n]) if n == "batch_size" else float(best[n])
        rows.append([HP_LABELS[n], REFERENCE_HP[n], opt, rng, bool(at_bound.get(n, False))])
    return header, rows


def validation_arrays(result: dict[str, Any], which: str) -> dict[str, np.ndarray]:
    """All validation episodes of one hyperparameter set, over its seeds, flattened."""
    runs = result["final"][which]["runs"]
    keys = ("episode_reward", "episode_steps", "episode_distance", "mean_reward_per_step")
    return {k: np.concatenate([np.asarray(r["validation"][k], float) for r in runs]) for k in keys}


def table6(result: dict[str, Any]) -> tuple[list[str], list[list[Any]]]:
    """Paper Table 6: max/min mean gain, distance and total reward over the validation runs.

    "Mean gain" is an episode's mean reward per step; each set is validated over
    n_seeds x val_episodes greedy episodes. Means are added for context.
    """
    header = [
        "Hyperparameter set", "runs",
        "Max mean gain", "Min mean gain",
        "Max travel distance (m)", "Min travel distance (m)",
        "Max total rewards", "Min total rewards",
        "Mean total rewards", "Mean travel distance (m)", "Mean steps",
    ]
    rows = []
    for which in SETS:
        a = validation_arrays(result, which)
        g, d, r = a["mean_reward_per_step"], a["episode_distance"], a["episode_reward"]
        rows.append([
            which, len(r),
            float(g.max()), float(g.min()), float(d.max()), float(d.min()),
            float(r.max()), float(r.min()), float(r.mean()), float(d.mean()),
            float(a["episode_steps"].mean()),
        ])
    return header, rows


def driving_markdown(result: dict[str, Any]) -> str:
    """What the final agents drove greedily, in metres and laps (never "learned to drive"):
    the validation track (the paper's validation) and, where recorded, one episode from the
    start line of the training track."""
    cfg = result["config"]
    rules = cfg.get("episode_rules", "paper")
    sections = [(cfg["val_track"], "validation", "the longest validation episode", rules)]
    if any("train_track_drive" in r for w in SETS for r in result["final"][w]["runs"]):
        sections.insert(0, (cfg["train_track"], "train_track_drive",
                            "one greedy episode from the start line", "paper"))
    lines: list[str] = []
    for track, key, what, rule_set in sections:
        lines += _driving_lines(result, track, key, what, rule_set, cfg["val_max_steps"])
    return "\n".join(lines) + "\n"


def _driving_lines(result: dict[str, Any], track: str, key: str, what: str, rules: str,
                   max_steps: int) -> list[str]:
    lap = result.get("track_lengths_m", {}).get(track)
    lines = ["## Driving: greedy on " + track, ""]
    if lap:
        lines += [f"A lap of {track} is {lap:,.0f} m. Per seed: {what} and the laps it covers "
                  f"(an episode ends when the car breaks the rules ({rules}) or after "
                  f"{max_steps:,} steps).", ""]
    best = 0.0
    for which in SETS:
        parts = []
        for r in result["final"][which]["runs"]:
            d = float(np.max(np.asarray(r[key]["episode_distance"], float)))
            best = max(best, d)
            parts.append(f"{d:,.0f} m" + (f" ({d / lap:.2f} laps)" if lap else ""))
        lines.append(f"- {which}: " + ", ".join(parts))
    if lap:
        lines += ["", f"At least one agent completed a lap of {track}." if best >= lap else
                  f"No agent completed a lap of {track} (the longest episode: {best:,.0f} m)."]
    return lines + [""]


def write_table(out_dir: Path, name: str, header: list[str], rows: list[list[Any]]) -> None:
    """`name`.md and `name`.csv in out_dir."""
    _write_text(out_dir / f"{name}.md", markdown_table(header, rows))
    _write_text(out_dir / f"{name}.csv", csv_text(header, rows))


def _write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


RECORD_COLUMNS = ["iteration", "whale", *HP_NAMES, "fitness", "status", "episodes",
                  "env_steps", "mean_episode_reward", "last_episode_reward"]


def write_records(out_dir: Path, records: list[dict[str, Any]]) -> None:
    """Every whale's record: whales.json (with learning curves) and whales.csv (one row each)."""
    atomic_write_json(out_dir / "whales.json", records)
    rows = []
    for r in records:
        rew = np.asarray(r["episode_reward"], float)
        rows.append([
            r["iteration"], r["whale"], *[r["hparams"][n] for n in HP_NAMES], r["fitness"],
            r["status"], len(rew), int(np.sum(r["episode_steps"])),
            float(rew.mean()) if rew.size else float("nan"),
            float(rew[-1]) if rew.size else float("nan"),
        ])
    (out_dir / "whales.csv").write_text(csv_text(RECORD_COLUMNS, rows))


def seed_scores(result: dict[str, Any], which: str) -> np.ndarray:
    """One validation score per training seed: the mean total reward of its greedy episodes."""
    runs = result["final"][which]["runs"]
    return np.array([np.mean(np.asarray(r["validation"]["episode_reward"], float))
                     for r in runs])


def statistics(result: dict[str, Any]) -> dict[str, Any]:
    """Optimised vs reference over the training seeds (`stats.compare`) and the seed scores."""
    opt, ref = seed_scores(result, "optimised"), seed_scores(result, "reference")
    r = stats.compare("optimised", opt, "reference", ref, unit="training seed")
    return r | {
        "score": "mean total reward of a training seed's greedy validation episodes",
        "per_seed": {"optimised": opt.tolist(), "reference": ref.tolist()},
        "seeds": {w: [run.get("seed") for run in result["final"][w]["runs"]] for w in SETS},
    }


def verdict(result: dict[str, Any]) -> str:
    """A plain sentence: is the optimised set's validation better than the reference's?"""
    return statistics(result)["sentence"]


def stats_markdown(result: dict[str, Any], st: dict[str, Any]) -> str:
    """The report's statistics section: sentence, table of the two sets, how it was computed."""
    header = ["set", "n seeds", "mean", "95 % CI", "per-seed values"]
    rows = [[g["name"], g["n"], g["mean"], f"[{fmt(g['lo'])}, {fmt(g['hi'])}]",
             ", ".join(fmt(v) for v in st["per_seed"][g["name"]])]
            for g in (st["a"], st["b"])]
    cfg = result["config"]
    note = (
        "Unit: the training seed. A seed's score is the mean total reward of its "
        f"{cfg.get('val_episodes', '?')} greedy validation episodes on "
        f"{cfg.get('val_track', '?')} (the episodes of one trained policy are not independent "
        f"samples, so they are averaged, not pooled). CI: {st['a']['method']} of the mean; "
        f"test: {st['test']['test']} ({st['test']['method']}). "
    )
    if min(st["a"]["n"], st["b"]["n"]) < 10:
        note += ("With fewer than about 10 seeds the percentile bootstrap interval covers the "
                 "true mean less often than 95 % (for 3 values it is their range, 75 % for a "
                 "symmetric distribution).")
    return "\n".join(["## Optimised vs reference: statistics", "", st["sentence"], "",
                      markdown_table(header, rows), note, ""])


def at_bound_warning(result: dict[str, Any]) -> str:
    """The search-range warning, or an empty string."""
    names = [n for n, v in result["search"].get("at_bound", {}).items() if v]
    if not names:
        return ""
    return (
        "**Warning: search-range problem.** The best whale sits within 1 % of a bound of the "
        f"search space for: {', '.join(names)}. The optimum may lie outside the range searched "
        "(the paper's own Table 5 optimum lies outside its Table 2 ranges); search again with "
        "a wider bound (`--space wide` when this was `paper`, or a custom `SearchSpace` with "
        "`woa_jax.optimize` and `experiment.Experiment(...).fitness`)."
    )


def bound_share_markdown(result: dict[str, Any]) -> str:
    """Per hyperparameter, the share of the search's evaluated points at each bound (or "")."""
    share = result["search"].get("bound_share")
    if not share:  # a result written before the share was recorded
        return ""
    n = result["search"].get("n_evaluations", "?")
    rows = [[HP_LABELS.get(k, k), f"{100 * v['lower']:.0f} %", f"{100 * v['upper']:.0f} %"]
            for k, v in share.items()]
    text = (f"Share of the search's {n} evaluated points within 1 % of a bound (a uniform "
            "search puts 1 % at each).")
    if result["config"].get("optimizer", "woa") == "woa":
        text += (" WOA's moves overshoot and clipping holds them on the bounds: on a "
                 "pure-noise fitness (8 whales x 10 iterations, 5 dimensions) 12 % of its "
                 "points lie at each bound and half of its runs end with the best point at a "
                 "bound (random search: 12 %; README, \"WOA's position bias\"), so a best "
                 "value at a bound is weak evidence that the optimum lies beyond it.")
    return "\n".join([text, "", markdown_table(["hyperparameter", "at lower bound",
                                                "at upper bound"], rows)])


FIGURES = [
    ("fig4_train_reward.png", "Fig. 4: best whale's training reward per episode"),
    ("fig5_train_steps.png", "Fig. 5: best whale's training steps per episode"),
    ("fig7_validation.png", "Fig. 7: validation reward and steps per episode, "
     "optimised vs reference"),
    ("convergence.png", "WOA convergence: best fitness per iteration"),
    ("whale_positions.png", "Whales' positions per iteration"),
]


def torcs_lines(pools: dict[str, dict[str, int]] | None) -> list[str]:
    """The report's TORCS section: what each pool of TORCS processes did (faults included)."""
    if not pools:
        return []
    keys = ("episodes", "launches", "faults_detected", "retries", "replayed_steps",
            "replay_mismatches", "episodes_cut", "invalid_episodes")
    rows = [[name] + [c.get(k, 0) for k in keys] for name, c in pools.items()]
    return ["", "## TORCS processes (this session)", "",
            markdown_table(["pool"] + list(keys), rows).rstrip("\n"),
            "", "A fault is a TORCS process that died or stopped answering; it is relaunched and "
            "its episode replayed (`retries`); `episodes_cut` could not be repaired and were "
            "truncated; `invalid_episodes` (SCR-compatible mode) were not scored."]


def write_report(out_dir: Path, result: dict[str, Any]) -> None:
    """Tables, records and report.md in out_dir, from the result dict."""
    h5, r5 = table5(result)
    h6, r6 = table6(result)
    write_table(out_dir, "table5", h5, r5)
    write_table(out_dir, "table6", h6, r6)
    write_records(out_dir, result["records"])
    st = statistics(result)
    atomic_write_json(out_dir / "stats.json", st)
    _write_text(out_dir / "report.md", report_markdown(result, h5, r5, h6, r6, st))


def report_markdown(result: dict[str, Any], h5, r5, h6, r6,
                    st: dict[str, Any] | None = None) -> str:
    """The text of report.md (`st`: the statistics, computed here when not given)."""
    st = statistics(result) if st is None else st
    cfg = result["config"]
    s = result["search"]
    t = result.get("timing", {})
    m = result.get("machine", {})
    per = (f"{cfg['total_steps']} env steps per training (episodes of at most "
           f"{cfg['max_steps']} steps)" if cfg.get("total_steps")
           else f"{cfg['episodes']} episodes of at most {cfg['max_steps']} steps per training")
    lines = [
        f"# {cfg.get('optimizer', 'woa').upper()}-tuned DDPG: run report ({cfg['preset']} "
        "preset)",
        "",
        f"Command: `{result.get('command', 'python -m woa_jax.run')}`",
        "",
        f"Backend {cfg['backend']} (validation: {cfg.get('validate_backend') or cfg['backend']}),"
        f" training track {cfg['train_track']}, validation track {cfg['val_track']}, "
        f"search space `{cfg['space']}`. {cfg['n_whales']} whales x {cfg['n_iterations']} "
        f"iterations ({s.get('n_evaluations', '?')} trainings in the search), "
        f"{per}; networks actor {cfg['actor_hidden']}, critic {cfg['critic_hidden']}; "
        f"final trainings over {cfg['n_seeds']} seed(s), each validated greedily for "
        f"{cfg['val_episodes']} episodes of at most {cfg['val_max_steps']} steps.",
        "",
        f"Wall time: {fmt(t.get('total_s', float('nan')))} s in total (search "
        f"{fmt(t.get('search_s', float('nan')))} s, final trainings "
        f"{fmt(t.get('final_s', float('nan')))} s, validation "
        f"{fmt(t.get('validation_s', float('nan')))} s; summed over sessions if resumed; "
        "compile time is inside the first chunk of each stage)."
        + (" Last session, from start to report (calibration included): "
           f"{fmt(t['last_session_s'])} s." if "last_session_s" in t else ""),
        "",
        "## Result",
        "",
        f"Best fitness of the search (accumulated training reward): {fmt(s['best_fitness'])}.",
        "",
    ]
    warn = at_bound_warning(result)
    if warn:
        lines += [warn, ""]
    share = bound_share_markdown(result)
    if share:
        lines += [share]
    lines += [stats_markdown(result, st)]
    lines += [driving_markdown(result)]
    lines += ["## Table 5: reference vs optimised hyperparameters", "", markdown_table(h5, r5)]
    lines += ["## Table 6: validation over all runs (mean gain = mean reward per step)", "",
              markdown_table(h6, r6)]
    lines += ["## Figures", ""]
    lines += [f"![{cap}]({name})\n\n*{cap}*\n" for name, cap in FIGURES]
    lines += ["## Files", "",
              "- `config.toml`: the resolved configuration (rerun with `--config`)",
              "- `table5.md/.csv`, `table6.md/.csv`: the tables above",
              "- `whales.json` (with learning curves) and `whales.csv`: every whale's record",
              "- `stats.json`: the statistics of optimised vs reference above",
              "- `result.json`: everything this report is made from",
              "- `final/agents.agent.msgpack`: the final agents (optimised seeds, then "
              "reference seeds); drive them in both backends with `python -m "
              "benchmarks.agent_transfer RUN_DIR/final/agents.agent.msgpack`",
              ""]
    lines += ["## Seeds", ""] + [f"- {k}: {v}" for k, v in result.get("seeds", {}).items()]
    lines += torcs_lines(result.get("torcs_pools"))
    lines += ["", "## Versions and machine", ""]
    lines += [f"- {k}: {v}" for k, v in m.items()]
    return "\n".join(lines) + "\n"
