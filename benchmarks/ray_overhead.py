"""Ray's overhead on one machine: one WOA iteration of 8 whales, local vs Ray (2 workers).

    python -m benchmarks.ray_overhead [--quick]

The same 8 whales (hyperparameters drawn from the wide search space; a fresh key per repeat)
train on the JAX backend through the two executors of `woa_jax.experiment.executors`, in
one process:

- local: one program of 8 whales in this process (lane groups of 1, the CPU default);
- ray: a local Ray of 2 CPUs, the default chunking (one chunk per worker: 2 tasks of 4
  whales, each one program on a worker), and one task of all 8.

Compile time is excluded (a warm-up iteration first, reported apart). Figures: medians of the
repeats of the iteration's wall time; Ray's overhead = the iteration's wall time minus the
longest task's own wall time on its worker (scheduling, argument and result transfer, worker
wake-up, driver bookkeeping), as a fraction of the iteration's wall time (target < 15%).
Writes benchmarks/results/ray_overhead.json with machine info and the load average.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results" / "ray_overhead.json"
TARGET = 0.15


def bench_config(quick: bool):
    """8 whales, 64-unit networks (the quick preset's), a short fixed step budget."""
    from woa_jax.experiment import config as C

    return C.resolve("smoke", dict(
        n_whales=8, n_iterations=1, total_steps=800 if quick else 3_000, max_steps=500,
        warmup_steps=500, chunk_steps=500, actor_hidden=(64, 64), critic_hidden=(64, 64),
        buffer_size=4_000, checkpoint_every_s=1e9, progress=False))


def whales(cfg, seed: int = 0) -> dict:
    """8 points of the wide space (as the WOA's first iteration draws them)."""
    import numpy as np

    from woa_jax.experiment.hparams import search_space

    sp = search_space(cfg.space)
    u = np.random.default_rng(seed).uniform(size=(cfg.n_whales, sp.n_dims))
    return {k: np.asarray(v) for k, v in sp.decode(u).items()}


def time_iterations(exp, values, keys) -> list[dict]:
    """Wall time of each iteration (one fitness call per key) through `exp`'s executor."""
    import numpy as np

    out = []
    for key in keys:
        t0 = time.monotonic()
        fit = exp.fitness(key, values)
        wall = time.monotonic() - t0
        res = exp._last_eval[2]
        task = float(np.max(res["task_s"])) if "task_s" in res else None
        out.append({"wall_s": wall, "task_s": task, "fitness": np.asarray(fit).tolist()})
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print its figures and write the JSON."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.ray_overhead")
    ap.add_argument("--quick", action="store_true", help="short budget, 2 repeats")
    ap.add_argument("--repeats", type=int, default=None)
    args = ap.parse_args(argv)
    repeats = args.repeats or (2 if args.quick else 5)

    import jax
    import numpy as np
    import ray

    from woa_jax import experiment
    from woa_jax.experiment import runtime, training
    from woa_jax.experiment.executors import RayExecutor

    load0 = os.getloadavg()
    # the runtime as `python -m woa_jax.run` (and its workers) resolves it: the deterministic
    # CPU flag (set before JAX starts), the compile cache, the lane group
    cfg = runtime.resolve(bench_config(args.quick).replace(
        compile_cache=runtime.default_compile_cache()))
    values = whales(cfg)
    root = jax.random.key(0)
    keys = [jax.random.fold_in(root, i) for i in range(repeats + 1)]
    tmp = Path(tempfile.mkdtemp(prefix="ray_overhead_"))

    def fresh_exp(name: str, executor):
        exp = experiment.Experiment(cfg, run_dir=tmp / name, executor=executor)
        exp.prepare()
        return exp

    exp_l = fresh_exp("local", None)  # the local executor on the experiment's engine
    t0 = time.monotonic()
    exp_l.fitness(keys[0], values)
    warm = {"local": time.monotonic() - t0}
    runs = {"local": time_iterations(exp_l, values, keys[1:])}

    t0 = time.monotonic()
    ray.init(num_cpus=2, include_dashboard=False, runtime_env={"env_vars": runtime.worker_env(cfg)})
    warm["ray_init"] = time.monotonic() - t0
    for mode, size in (("ray_2x4", 0), ("ray_1x8", 8)):  # 0: default, one chunk per worker
        exp_r = fresh_exp(mode, RayExecutor(chunk_size=size))
        t0 = time.monotonic()
        exp_r.fitness(keys[0], values)
        warm[mode] = time.monotonic() - t0
        runs[mode] = time_iterations(exp_r, values, keys[1:])
    ray.shutdown()

    med = statistics.median
    wall = {m: med([r["wall_s"] for r in rs]) for m, rs in runs.items()}
    over = {m: med([(r["wall_s"] - r["task_s"]) / r["wall_s"] for r in runs[m]])
            for m in ("ray_2x4", "ray_1x8")}
    over_s = {m: med([r["wall_s"] - r["task_s"] for r in runs[m]]) for m in over}
    fit = {m: np.array([r["fitness"] for r in rs]) for m, rs in runs.items()}
    rel = {m: float(np.max(np.abs(fit[m] - fit["local"]) / np.abs(fit["local"])))
           for m in over}
    same = {m: bool(np.array_equal(fit[m], fit["local"])) for m in over}
    vs_local = (wall["ray_1x8"] - wall["local"]) / wall["ray_1x8"]
    load1 = os.getloadavg()
    out = {
        "benchmark": "ray_overhead", "quick": args.quick, "repeats": repeats,
        "workload": {"whales": cfg.n_whales, "steps_per_whale": cfg.total_steps,
                     "networks": [list(cfg.actor_hidden), list(cfg.critic_hidden)],
                     "backend": cfg.backend, "ray_workers": 2,
                     "lane_group": training.lane_group(cfg)},
        "iteration_s": wall,
        "ray_overhead_fraction": over, "ray_overhead_s": over_s,
        "ray_1x8_minus_local_fraction": vs_local,
        "target_overhead_fraction": TARGET,
        "overhead_ok": {m: v < TARGET for m, v in over.items()},
        "speedup_vs_local": {m: wall["local"] / wall[m] for m in over},
        "bitwise_equal_fitness_vs_local": same,
        "max_rel_fitness_diff_vs_local": rel,
        "warmup_incl_compile_s": warm,
        "runs": runs,
        "machine": {"cpu_count": os.cpu_count(), "jax": jax.__version__, "ray": ray.__version__,
                    "numpy": np.__version__, "platform": platform.platform(),
                    "date": datetime.datetime.now().isoformat(timespec="seconds"),
                    "load_avg_start": load0, "load_avg_end": load1,
                    "under_load": max(load0[0], load1[0]) > 0.5 * (os.cpu_count() or 1),
                    "xla_flags": os.environ.get("XLA_FLAGS", "")},
    }
    print(f"one WOA iteration, {cfg.n_whales} whales x {cfg.total_steps} steps (JAX backend), "
          f"medians of {repeats}, 2 Ray workers:")
    print(f"  local (one program of 8):         {wall['local']:7.2f} s")
    for m, label in (("ray_2x4", "ray, default: 2 tasks of 4:"), ("ray_1x8", "ray, 1 task of 8:")):
        print(f"  {label:32s} {wall[m]:7.2f} s  x{wall['local'] / wall[m]:.2f} vs local; "
              f"overhead {over_s[m]:.2f} s = {100 * over[m]:.1f}% of the iteration "
              f"({'ok' if over[m] < TARGET else 'MISSED'} < {100 * TARGET:.0f}%); bitwise "
              f"{same[m]}, max rel. fitness diff {rel[m]:.1e}")
    print(f"  1 task of 8 vs local (same program): {100 * vs_local:+.1f}% of the iteration")
    print("  warm-up incl. compile: " + ", ".join(f"{k} {v:.1f} s" for k, v in warm.items())
          + f"; load {load0[0]:.1f} -> {load1[0]:.1f} on {os.cpu_count()} cores")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json_text(out, indent=1) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
