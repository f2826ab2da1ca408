"""Do the two backends rank hyperparameter sets alike? WOA's fitness on the JAX car and in TORCS.

    python -m benchmarks.rank_check [--quick] [--sets K] [--steps N] [--seed S]

K hyperparameter sets (the reference set and K - 1 drawn uniformly from the `wide` space's
unit box with seed S) train as one population with DDPG on Aalborg, once with
`--backend jaxsim` and once with `--backend torcs` (real TORCS, lockstep), with the same
budget (N env steps per whale), the same training key and the quick preset's other settings
(64-unit nets). The fitness is the pipeline's own (`woa_jax.experiment`: the accumulated
training reward, what WOA ranks). Reports both fitness vectors and Spearman's rank
correlation between them (`scipy.stats.spearmanr`) with its p-value, whatever they are:
issue 13's rank check, what the JAX surrogate is for. `--quick`: 6 sets, 3,000 steps.
Needs `python -m torcs_bridge.install`. Writes `benchmarks/results/rank_check.json`.
"""

from __future__ import annotations

import argparse
import datetime
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results"
BACKENDS = ("jaxsim", "torcs")


def draw_sets(k: int, seed: int, space_name: str = "wide") -> dict[str, np.ndarray]:
    """The reference set and k - 1 uniform draws from the space's unit box (decoded)."""
    from ddpg_jax import HP_NAMES, REFERENCE_HP
    from woa_jax.experiment.hparams import search_space

    if k < 2:
        raise SystemExit(f"--sets: at least 2 hyperparameter sets, got {k}")
    space = search_space(space_name)
    vals = space.decode(np.random.default_rng(seed).uniform(size=(k - 1, space.n_dims)))
    return {n: np.concatenate([[REFERENCE_HP[n]], np.asarray(vals[n], np.float64)])
            for n in HP_NAMES}


def backend_fitness(backend: str, values: dict[str, np.ndarray], steps: int, seed: int,
                    work: Path, car: dict[str, Any] | None = None) -> tuple[np.ndarray, float]:
    """Train the sets as one population on one backend; (fitness per set, wall seconds).
    ``car``: config options of the car and the rules (jax_car, gear_down_margin_kmh, walls,
    no_progress_steps; TORCS takes the gearbox's and the rules')."""
    import jax

    from woa_jax.experiment import Experiment, config
    from woa_jax.experiment.progress import RunProgress

    n = len(next(iter(values.values())))
    cfg = config.resolve("quick", {"backend": backend, "total_steps": steps,
                                   "explore_steps": min(steps, 80_000), "n_whales": n,
                                   "warmup_steps": min(1_000, steps // 3),
                                   "chunk_steps": min(2_000, steps),
                                   "checkpoint_every_s": 0.0, **(car or {})})
    exp = Experiment(cfg, run_dir=work / backend, progress=RunProgress(1, quiet=True))
    (work / backend).mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    try:
        fit = exp.fitness(jax.random.key(seed), values)
    finally:
        exp.engine.close()
    return np.asarray(fit, np.float64), time.perf_counter() - t0


def rank_correlation(a: np.ndarray, b: np.ndarray) -> dict[str, float | None]:
    """Spearman's rho and its two-sided p-value (None where a vector is constant)."""
    from scipy.stats import spearmanr

    if np.ptp(a) == 0 or np.ptp(b) == 0:
        return {"spearman_rho": None, "p_value": None}
    r = spearmanr(a, b)
    return {"spearman_rho": float(r.statistic), "p_value": float(r.pvalue)}


def markdown(values: dict[str, np.ndarray], fit: dict[str, np.ndarray], corr: dict) -> str:
    """One row per set: its hyperparameters, fitness and rank on each backend."""
    ranks = {b: np.argsort(np.argsort(-f)) + 1 for b, f in fit.items()}
    lines = ["| set | actor lr | critic lr | gamma | tau | batch | fitness JAX car (rank) | "
             "fitness TORCS (rank) |", "|---|---|---|---|---|---|---|---|"]
    for i in range(len(fit["jaxsim"])):
        lines.append(
            f"| {'reference' if i == 0 else i} | {values['actor_lr'][i]:.2e} | "
            f"{values['critic_lr'][i]:.2e} | {values['gamma'][i]:.4f} | "
            f"{values['tau'][i]:.2e} | {int(values['batch_size'][i])} | "
            + " | ".join(f"{fit[b][i]:,.0f} ({ranks[b][i]})" for b in BACKENDS) + " |")
    rho = corr["spearman_rho"]
    lines.append("")
    lines.append("Spearman's rho between backends: " + (
        "undefined (a constant fitness vector)" if rho is None else
        f"{rho:+.3f} (p = {corr['p_value']:.3f}, {len(fit['jaxsim'])} sets)"))
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Train the sets on both backends, print the table, write the JSON (and .md)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.rank_check", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="6 sets, 3,000 steps per whale")
    ap.add_argument("--sets", type=int, default=None, help="hyperparameter sets (default 6)")
    ap.add_argument("--steps", type=int, default=None,
                    help="env steps per whale on each backend (default 30,000)")
    ap.add_argument("--seed", type=int, default=0, help="draws and training key (default 0)")
    ap.add_argument("--jax-car", default="kinematic", choices=("kinematic", "tyre_slip", "dynamic"),
                    help="the JAX car's model (the pipeline's --jax-car; default kinematic)")
    ap.add_argument("--gear-down-margin-kmh", type=float, default=0.0, metavar="KMH",
                    help="the gearbox's hysteresis on both backends (default 0)")
    ap.add_argument("--walls", action="store_true",
                    help="TORCS's walls on the JAX car (the pipeline's --walls)")
    ap.add_argument("--no-progress-steps", type=int, default=-1, metavar="N",
                    help="both backends: an episode ends after N steps below 5 km/h (the "
                    "pipeline's --no-progress-steps; default -1, the quick preset's rules)")
    ap.add_argument("--out", default=str(RESULTS / "rank_check.json"))
    args = ap.parse_args(argv)
    car = {"jax_car": args.jax_car, "gear_down_margin_kmh": args.gear_down_margin_kmh,
           "walls": args.walls, "no_progress_steps": args.no_progress_steps}
    from woa_jax.experiment.runtime import deterministic_cpu

    deterministic_cpu()
    k = args.sets or 6
    steps = args.steps or (3_000 if args.quick else 30_000)
    if steps < 100:
        raise SystemExit(f"--steps: at least 100 env steps per whale, got {steps}")
    values = draw_sets(k, args.seed)
    fit, wall = {}, {}
    with tempfile.TemporaryDirectory(prefix="rank-check-") as tmp:
        for b in BACKENDS:
            print(f"training {k} sets x {steps:,} steps on {b} ...", flush=True)
            fit[b], wall[b] = backend_fitness(b, values, steps, args.seed, Path(tmp), car)
    corr = rank_correlation(fit["jaxsim"], fit["torcs"])
    table = markdown(values, fit, corr)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    payload: dict[str, Any] = {
        "benchmark": "rank_check", "quick": args.quick, "seed": args.seed, "car": car,
        "steps_per_whale": steps, "sets": {n: v.tolist() for n, v in values.items()},
        "fitness": {b: f.tolist() for b, f in fit.items()}, **corr,
        "wall_s": {b: round(w, 1) for b, w in wall.items()},
        "date": datetime.datetime.now().isoformat(timespec="seconds")}
    out.write_text(json_text(payload, indent=1) + "\n")
    out.with_suffix(".md").write_text("# Rank check: WOA's fitness on both backends\n\n" + table)
    print(table)
    print(f"wrote {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
