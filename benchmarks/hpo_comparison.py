"""Does WOA help? WOA, random search, PSO and TPE on the same DDPG budget, over seeds.

    python -m benchmarks.hpo_comparison                # quick preset, 5 seeds, 4 optimizers
    python -m benchmarks.hpo_comparison --seeds 4      # what was run (README)
    python -m benchmarks.hpo_comparison --quick        # smoke nets, 4 x 3, 2 seeds (~1 min)

Every (optimizer, seed) run is the pipeline's search stage (`python -m woa_jax.run
--optimizer O --seed S` on the JAX backend): N trainings per iteration, T iterations, the
same training keys. All runs advance in lockstep and one iteration's trainings of all runs
are one population program, so the comparison costs one program per iteration; iteration 0
(shared by all optimizers of a seed, see `woa_jax.optimizers`) is trained once per seed.

Then each run's best hyperparameters, and the reference set (Lillicrap), are trained once
more with the pipeline's first final-stage key of that seed and validated greedily on the
validation track (Alpine-1). Outputs: per optimizer the best-so-far fitness per iteration
(plot: mean and min-max over seeds), final best fitness and validation reward with 95 %
bootstrap CIs, a Mann-Whitney U test of WOA against each alternative, and each optimizer's
own overhead (its ask + tell wall time). Everything is cached under --work-dir: a killed
run resumes where it stopped (finished trainings are reused, unfinished ones continue from
their last checkpoint).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.config import HP_NAMES
from woa_jax.experiment.runstore import json_text

OUT = Path(__file__).resolve().parent / "results"


def fitness_key(seed: int, t: int) -> Any:
    """The pipeline's training key of iteration t for this seed (as `optimize` derives it)."""
    from woa_jax.optimizers import iteration_keys, seed_keys

    return iteration_keys(seed_keys(seed)[1], t)[2]


def final_key(seed: int, n_seeds: int) -> np.ndarray:
    """The pipeline's key of its first final-stage training for this seed (raw uint32[2])."""
    from ddpg_jax.train import key_data
    from woa_jax.experiment.stages import final_keys

    return np.asarray(key_data(final_keys(seed, n_seeds)[0]))


def decode(space, x: np.ndarray) -> dict[str, np.ndarray]:
    """Decoded hyperparameters of box points [n, 5] (batch size as int32)."""
    v = space.decode(x)
    return {n: np.asarray(v[n]) for n in HP_NAMES}


class Lanes:
    """One population's whales, deduplicated by (key, hyperparameters)."""

    def __init__(self):
        self.keys: list[np.ndarray] = []
        self.values: list[dict[str, Any]] = []
        self.index: dict[bytes, int] = {}

    def add(self, key: np.ndarray, values: dict[str, Any]) -> int:
        sig = key.tobytes() + b"".join(np.asarray(values[n]).tobytes() for n in HP_NAMES)
        if sig not in self.index:
            self.index[sig] = len(self.keys)
            self.keys.append(np.asarray(key, np.uint32))
            self.values.append(values)
        return self.index[sig]

    def arrays(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        vals = {n: np.asarray([v[n] for v in self.values]) for n in HP_NAMES}
        return np.stack(self.keys), vals


def train_lanes(exp, lanes: Lanes, name: str, keep_state: bool):
    """Train the lanes as one population (cached and checkpointed under the work dir)."""
    from woa_jax.experiment.runstore import eval_id
    from woa_jax.experiment.training import hparams

    keys, vals = lanes.arrays()
    trainer = exp.engine.trainer(len(keys), exp.max_batch)
    work = exp.run_dir / "evals" / f"{name}-{eval_id(keys, vals)}"
    exp.progress.phase(f"{name}: {len(keys)} trainings as one population")
    res, state = exp.train(trainer, keys, hparams(vals), work, keep_state=keep_state,
                           phase=name)
    return res, state, trainer


def search(exp, space, optimizers: list[str], seeds: list[int]) -> dict[tuple, dict]:
    """All (optimizer, seed) searches in lockstep; per run its history and overhead."""
    from ddpg_jax.train import whale_keys
    from woa_jax.optimizers import make_optimizer, score

    cfg = exp.cfg
    n, t_max = cfg.n_whales, cfg.n_iterations
    runs = {(o, s): {"opt": make_optimizer(o, n_dims=space.n_dims, n_whales=n,
                                           n_iterations=t_max, seed=s),
                     "x": [], "fitness": [], "values": [], "overhead_s": 0.0}
            for o in optimizers for s in seeds}
    for t in range(t_max):
        lanes, where = Lanes(), {}
        for (o, s), r in runs.items():
            t0 = time.perf_counter()
            x = np.asarray(r["opt"].ask(t), np.float32)
            r["overhead_s"] += time.perf_counter() - t0
            vals = decode(space, x)
            wk = np.asarray(whale_keys(fitness_key(s, t), n))
            where[(o, s)] = [lanes.add(wk[i], {k: vals[k][i] for k in HP_NAMES}) for i in range(n)]
            r["x"].append(x)
            r["values"].append(vals)
        res, _, _ = train_lanes(exp, lanes, f"iter{t}", keep_state=False)
        fit = np.asarray(res["fitness"], np.float64)
        for run, r in runs.items():
            f = fit[where[run]]
            t0 = time.perf_counter()
            r["opt"].tell(t, r["x"][-1], f)
            r["overhead_s"] += time.perf_counter() - t0
            r["fitness"].append(f)
        best = max(float(np.nanmax(np.stack(r["fitness"]))) for r in runs.values())
        exp.progress.set_best(best)
        exp.progress.message(f"iteration {t}: {len(lanes.keys)} trainings for {len(runs)} "
                             f"runs; best fitness so far {best:.4g}")
    for r in runs.values():
        f = np.stack(r["fitness"])
        s = score(f, True)
        i_t, i_w = np.unravel_index(int(np.argmin(s)), s.shape)
        r["best_values"] = {k: r["values"][i_t][k][i_w].item() for k in HP_NAMES}
        r["best_fitness"] = float(f[i_t, i_w])
        r["best_so_far"] = np.maximum.accumulate(np.nanmax(np.where(np.isfinite(f), f,
                                                                    -np.inf), axis=1))
    return runs


def validate(exp, runs: dict[tuple, dict], seeds: list[int], ref: dict[str, Any]):
    """Train each run's best and the reference once per seed (paired keys); validate all."""
    import jax

    lanes = Lanes()
    lane_of = {run: lanes.add(final_key(run[1], exp.cfg.n_seeds), r["best_values"])
               for run, r in runs.items()}
    ref_lane = {s: lanes.add(final_key(s, exp.cfg.n_seeds), ref) for s in seeds}
    res, state, trainer = train_lanes(exp, lanes, "final", keep_state=True)
    cache = exp.run_dir / "validation.json"  # per-lane mean episode reward, once validated
    if cache.exists():
        score = np.asarray(json.loads(cache.read_text()), np.float64)
    else:
        exp.progress.phase(f"validation of {len(lanes.keys)} agents")
        t0 = time.monotonic()
        val = exp.engine.evaluate(jax.random.fold_in(jax.random.key(0), 2), trainer, state)
        score = np.asarray(val["episode_reward"], np.float64).mean(axis=1)
        exp.add_time("validation", time.monotonic() - t0)
        cache.write_text(json_text(score.tolist(), indent=None))
    for run, r in runs.items():
        r["validation_reward"] = float(score[lane_of[run]])
        r["final_training_fitness"] = float(res["fitness"][lane_of[run]])
    return {s: float(score[ref_lane[s]]) for s in seeds}


def summarise(runs: dict[tuple, dict], ref_val: dict[int, float], optimizers: list[str],
              seeds: list[int]) -> dict[str, Any]:
    """Per optimizer: means with CIs, rank tests against WOA, overheads."""
    from woa_jax.experiment import stats

    ref = [ref_val[s] for s in seeds]
    out: dict[str, Any] = {"reference_validation": {"per_seed": ref, **stats.mean_ci(ref)}}
    for o in optimizers:
        best = [runs[o, s]["best_fitness"] for s in seeds]
        val = [runs[o, s]["validation_reward"] for s in seeds]
        row = {"best_fitness": {"per_seed": best, **stats.mean_ci(best)},
               "validation": {"per_seed": val, **stats.mean_ci(val)},
               "vs_reference": stats.compare(o, val, "reference", ref, unit="seed"),
               "overhead_s": {"per_seed": [runs[o, s]["overhead_s"] for s in seeds],
                              "median": statistics.median(runs[o, s]["overhead_s"]
                                                          for s in seeds)},
               "best_so_far": np.stack([runs[o, s]["best_so_far"] for s in seeds]).tolist()}
        if o != "woa" and "woa" in optimizers:
            woa_best = [runs["woa", s]["best_fitness"] for s in seeds]
            woa_val = [runs["woa", s]["validation_reward"] for s in seeds]
            row["woa_vs_this"] = {
                "best_fitness": stats.compare("woa", woa_best, o, best, unit="seed"),
                "validation": stats.compare("woa", woa_val, o, val, unit="seed")}
        out[o] = row
    return out


def _ci(d: dict) -> str:
    return f"{d['mean']:.4g} [{d['lo']:.4g}, {d['hi']:.4g}]"


def markdown(summary: dict[str, Any], optimizers: list[str], n_seeds: int) -> str:
    """The result table."""
    lines = ["| optimizer | final best fitness, mean [95% CI] | p vs WOA | "
             "validation reward, mean [95% CI] | p vs WOA | own overhead s (median) |",
             "|---|---|---|---|---|---|"]
    for o in optimizers:
        r = summary[o]
        pb = pv = "-"
        if "woa_vs_this" in r:
            pb = f"{r['woa_vs_this']['best_fitness']['test']['p_value']:.3g}"
            pv = f"{r['woa_vs_this']['validation']['test']['p_value']:.3g}"
        lines.append(f"| {o} | {_ci(r['best_fitness'])} | {pb} | {_ci(r['validation'])} | "
                     f"{pv} | {r['overhead_s']['median']:.3g} |")
    lines.append(f"| reference (Lillicrap) | - | - | {_ci(summary['reference_validation'])} "
                 "| - | - |")
    lines.append("")
    lines.append(f"{n_seeds} seeds per optimizer; p: two-sided Mann-Whitney U, WOA against "
                 "the row's optimizer, over seeds; CIs: percentile bootstrap of the mean over "
                 "seeds (narrow for few seeds).")
    return "\n".join(lines)


def plot(summary: dict[str, Any], optimizers: list[str], path: Path) -> None:
    """Best-so-far fitness per iteration (mean, min-max band) and validation per run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for o in optimizers:
        b = np.asarray(summary[o]["best_so_far"])
        t = np.arange(b.shape[1])
        (line,) = ax1.plot(t, b.mean(axis=0), marker="o", label=o)
        ax1.fill_between(t, b.min(axis=0), b.max(axis=0), alpha=0.15, color=line.get_color())
    ax1.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax1.set_xlabel("iteration (0 = initial population, shared)")
    ax1.set_ylabel("best-so-far fitness (training reward)")
    ax1.set_title("Search: mean and min-max over seeds")
    ax1.legend()
    names = [*optimizers, "reference"]
    vals = [summary[o]["validation"]["per_seed"] for o in optimizers]
    vals.append(summary["reference_validation"]["per_seed"])
    for i, v in enumerate(vals):
        ax2.scatter(np.full(len(v), i) + np.linspace(-0.12, 0.12, len(v)), v, s=25)
        ax2.hlines(np.mean(v), i - 0.25, i + 0.25, color="k")
    ax2.set_xticks(range(len(names)), names)
    ax2.set_ylabel("validation reward per episode")
    ax2.set_title("Validation of each run's best (bar: mean)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.hpo_comparison",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    p.add_argument("--quick", action="store_true",
                   help="smoke preset with 4 trainings x 3 iterations, 2 seeds (a plumbing "
                   "check, about a minute)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per optimizer (default 5)")
    p.add_argument("--optimizers", default="woa,random,pso,tpe",
                   help="comma separated, from woa, random, pso, tpe (default all)")
    p.add_argument("--preset", default=None, help="budget preset (default quick)")
    p.add_argument("--work-dir", default=None,
                   help="cache of trainings, resumable (default runs/hpo_comparison-<preset>"
                   "-<seeds>)")
    p.add_argument("--out", default=None, help="JSON output (default "
                   "benchmarks/results/hpo_comparison[_quick].json; the plot and table "
                   "beside it)")
    p.add_argument("--no-progress", action="store_true", help="plain log lines only")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from woa_jax.experiment.runtime import deterministic_cpu
    from woa_jax.optimizers import OPTIMIZERS

    optimizers = [o.strip() for o in args.optimizers.split(",") if o.strip()]
    bad = [o for o in optimizers if o not in OPTIMIZERS]
    if bad or not optimizers:
        raise SystemExit(f"--optimizers: unknown {bad}; allowed: {list(OPTIMIZERS)}")
    preset = args.preset or ("smoke" if args.quick else "quick")
    n_seeds = args.seeds or (2 if args.quick else 5)
    if n_seeds < 1:
        raise SystemExit(f"--seeds must be >= 1, got {n_seeds}")
    deterministic_cpu()
    from ddpg_jax import REFERENCE_HP
    from woa_jax.experiment import Experiment
    from woa_jax.experiment import config as cfgmod
    from woa_jax.experiment.hparams import search_space
    from woa_jax.experiment.progress import RunProgress
    from woa_jax.experiment.runstore import CONFIG_FILE, prepare_run_dir
    from woa_jax.experiment.runtime import enable_compile_cache, machine_info, resolve

    quick = {"n_whales": 4, "n_iterations": 3} if args.quick and not args.preset else {}
    # the runtime resolved before the work dir's config check (as the command line does)
    cfg = resolve(cfgmod.resolve(preset, {"progress": not args.no_progress, **quick}))
    seeds = list(range(n_seeds))
    tag = f"{preset}-quick" if quick else preset
    work = Path(args.work_dir or f"runs/hpo_comparison-{tag}-{n_seeds}")
    # the cache is keyed by training keys and hyperparameters only: refuse another config
    prepare_run_dir(work, cfg, resume=(work / CONFIG_FILE).exists())
    enable_compile_cache()
    n, t_max, o_n = cfg.n_whales, cfg.n_iterations, len(optimizers)
    total = n * n_seeds * (1 + (t_max - 1) * o_n) + (o_n + 1) * n_seeds
    exp = Experiment(cfg, run_dir=work, progress=RunProgress(total, enabled=cfg.progress))
    space = search_space(cfg.space)
    started = work / "started.json"  # the machine and commit that began the trainings
    if not started.exists():
        started.write_text(json_text({**machine_info(), "loadavg_start": os.getloadavg()},
                                      indent=1) + "\n")
    t0 = time.monotonic()
    with exp.progress:
        runs = search(exp, space, optimizers, seeds)
        ref_val = validate(exp, runs, seeds, {k: REFERENCE_HP[k] for k in HP_NAMES})
    wall = time.monotonic() - t0
    train_s = sum(exp._timing.values())  # all sessions' training and validation time
    exp.engine.close()
    summary = summarise(runs, ref_val, optimizers, seeds)
    table = markdown(summary, optimizers, n_seeds)
    default_out = OUT / f"hpo_comparison{'_quick' if args.quick else ''}.json"
    out = Path(args.out) if args.out else default_out
    plot_path = out.with_suffix(".png")
    plot(summary, optimizers, plot_path)
    command = "python -m benchmarks.hpo_comparison " + " ".join(argv or sys.argv[1:])
    result = {"benchmark": "hpo_comparison", "command": command.strip(),
              "preset": preset, "config": cfg.to_dict(), "seeds": seeds,
              "optimizers": optimizers, "session_wall_s": wall, "timing": exp._timing,
              "training_s": train_s,
              "machine": json.loads(started.read_text()),
              "machine_at_report": {**machine_info(), "loadavg_end": os.getloadavg()},
              "summary": summary, "markdown": table, "plot": plot_path.name,
              "runs": [{"optimizer": o, "seed": s, "best_values": r["best_values"],
                        "best_fitness": r["best_fitness"],
                        "best_so_far": r["best_so_far"].tolist(),
                        "fitness": np.stack(r["fitness"]).tolist(),
                        "validation_reward": r["validation_reward"],
                        "reference_validation_reward": ref_val[s],
                        "overhead_s": r["overhead_s"]} for (o, s), r in runs.items()]}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text(result, indent=1) + "\n")
    out.with_suffix(".md").write_text(f"# HPO comparison\n\n`{result['command']}` "
                                      f"({train_s / 60:.1f} min of training)\n\n{table}\n")
    print(table)
    for o in optimizers:
        if "woa_vs_this" in summary[o]:
            print(f"\nWOA vs {o} (validation): "
                  f"{summary[o]['woa_vs_this']['validation']['sentence']}")
    print(f"\ntraining {train_s / 60:.1f} min (this session {wall / 60:.1f} min); wrote {out}, "
          f"{plot_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
