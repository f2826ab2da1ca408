"""optimize() call times on the 30-D sphere (30 whales, 500 iterations) next to mealpy's.

    python -m benchmarks.optimize_calls            # 5 rounds, 10 later calls each, mealpy x5
    python -m benchmarks.optimize_calls --quick    # 3 rounds, 5 later calls, mealpy x3 (~1 min)

A round runs two fresh processes one after the other, both with JAX's persistent
compilation cache in the same new directory under a temp dir: the first process's first
`optimize()` call is cold (it traces, compiles and fills the cache), the second's finds the
cache warm. Each process then times its later calls (the same fitness function, other
seeds), which `optimize`'s in-process cache serves without tracing or compiling. Figures are
medians over rounds (later calls: over every later call of every process). The JAX
backend's start-up (`jax.devices()`) is timed apart from the first call.

mealpy's `OriginalWOA` runs the same problem (F1 of `benchmarks.woa_functions`: the sphere
on [-100, 100]^30, minimised, 30 whales, 500 epochs), one single call per subprocess through
that benchmark's worker in `.venv-mealpy` (see its docstring); without that venv (or with
--no-mealpy) the comparison is skipped, and the output and the JSON say so.
Writes benchmarks/results/optimize_calls.json (or --out).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from benchmarks.woa_functions import MEALPY_PYTHON, ROOT, _machine, run_mealpy
from woa_jax.experiment.runstore import json_text

DIM, WHALES, ITERATIONS = 30, 30, 500
LO, HI = -100.0, 100.0  # F1's box
NAMES = tuple(f"x{i}" for i in range(DIM))
LIMIT_LATER_S, LIMIT_FIRST_WARM_S = 0.3, 3.0  # issue 18's acceptance
NOTES = ("first_s is the first optimize() call after imports and jax.devices(); mealpy's "
         "single_call_s is its solve() alone (imports excluded), OriginalWOA's own variant "
         "(see benchmarks.woa_functions' notes). The best fitness is not comparable: mealpy "
         "searches [-100, 100]^30 itself, where WOA's pull towards the origin (it is not "
         "translation invariant: D = |C X* - X| scales the leader by C, Eq. 1-2, 7-8) points "
         "at the sphere's minimum, while optimize() searches the unit box, whose origin is "
         "the corner (-100, ..., -100); "
         "the same optimize() run on a sphere centred on that corner reaches 0.0.")


def sphere(values):
    """F1, the sphere: sum of squares over the 30 dimensions (one value per whale)."""
    import jax.numpy as jnp

    x = jnp.stack([values[n] for n in NAMES], axis=-1)
    return jnp.sum(x * x, axis=-1)


def worker(cache_dir: str, n_later: int) -> dict:
    """In a fresh process: the first optimize() call, then `n_later` calls (seeds 1, 2, ...)."""
    t0 = time.perf_counter()
    import jax

    from woa_jax import optimize
    from woa_jax.search import cache_info
    from woa_jax.space import SearchSpace, Uniform

    import_s = time.perf_counter() - t0
    # the application root's one call (what a notebook does once; see woa_jax.search)
    jax.config.update("jax_compilation_cache_dir", cache_dir)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
    t0 = time.perf_counter()
    jax.devices()
    init_s = time.perf_counter() - t0
    space = SearchSpace({n: Uniform(LO, HI) for n in NAMES})
    kw = dict(n_whales=WHALES, n_iterations=ITERATIONS, maximize=False)

    def call(seed: int) -> tuple[float, float]:
        t = time.perf_counter()
        r = optimize(sphere, space, seed=seed, **kw)
        return time.perf_counter() - t, r.best_fitness

    first_s, first_best = call(0)
    later = [call(seed) for seed in range(1, n_later + 1)]
    info = cache_info()
    assert info == {"entries": 1, "hits": n_later, "misses": 1}, info
    return {"import_s": import_s, "backend_init_s": init_s, "first_s": first_s,
            "later_s": [t for t, _ in later], "best_fitness": [first_best] + [b for _, b in later],
            "cache_info": info, "jax_backend": jax.default_backend()}


def _run_worker(cache_dir: str, n_later: int) -> dict:
    cmd = [sys.executable, "-m", "benchmarks.optimize_calls", "--worker", cache_dir,
           "--later", str(n_later)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=900,
                         cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"optimize_calls worker failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _files(path: str) -> int:
    return sum(len(f) for _, _, f in os.walk(path))


def main(argv: list[str] | None = None) -> int:
    """Entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="3 rounds, 5 later calls, mealpy x3")
    ap.add_argument("--rounds", type=int, default=None)
    ap.add_argument("--later", type=int, default=None, help="later calls per process")
    ap.add_argument("--mealpy-runs", type=int, default=None)
    ap.add_argument("--no-mealpy", action="store_true")
    ap.add_argument("--worker", metavar="CACHE_DIR", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" /
                                         "optimize_calls.json"))
    args = ap.parse_args(argv)
    rounds = args.rounds or (3 if args.quick else 5)
    n_later = args.later or (5 if args.quick else 10)
    n_mealpy = args.mealpy_runs or (3 if args.quick else 5)
    if args.worker is not None:
        print(json.dumps(worker(args.worker, n_later)))
        return 0

    machine = _machine()
    print(f"machine: {machine['cpu_count']} cpus, jax {machine['jax_version']}, "
          f"load {machine['loadavg_start']}")
    cfg = {"dim": DIM, "bounds": [LO, HI], "whales": WHALES, "iterations": ITERATIONS,
           "rounds": rounds, "later_calls": n_later, "mealpy_runs": n_mealpy,
           "quick": args.quick, "persistent_cache_min_compile_time_secs": 0}
    procs = []
    with tempfile.TemporaryDirectory(prefix="optimize_calls_") as tmp:
        for i in range(rounds):
            cache = str(Path(tmp) / f"xla_{i}")
            cold = _run_worker(cache, n_later)
            cold["cache_files"] = _files(cache)
            warm = _run_worker(cache, n_later)
            procs += [{"round": i, "cache": "cold", **cold}, {"round": i, "cache": "warm", **warm}]
            print(f"round {i}: first call cold {cold['first_s']:.2f}s "
                  f"({cold['cache_files']} cache files written), warm {warm['first_s']:.2f}s; "
                  f"later calls median {statistics.median(cold['later_s'] + warm['later_s']):.3f}s"
                  f"; backend start {cold['backend_init_s']:.2f}s / {warm['backend_init_s']:.2f}s")

    def med(key, which):
        return statistics.median(p[key] for p in procs if p["cache"] == which)

    later_all = [t for p in procs for t in p["later_s"]]
    summary = {
        "first_call_cold_s": med("first_s", "cold"),
        "first_call_warm_cache_s": med("first_s", "warm"),
        "later_call_median_s": statistics.median(later_all),
        "later_call_max_s": max(later_all),
        "backend_init_s": statistics.median(p["backend_init_s"] for p in procs),
        "import_s": statistics.median(p["import_s"] for p in procs),
        "best_fitness_seed0": procs[0]["best_fitness"][0],
    }
    summary["first_call_warm_plus_backend_init_s"] = (
        statistics.median(p["first_s"] + p["backend_init_s"] for p in procs
                          if p["cache"] == "warm"))
    print(f"first call: cold {summary['first_call_cold_s']:.2f}s, warm persistent cache "
          f"{summary['first_call_warm_cache_s']:.2f}s (+{summary['backend_init_s']:.2f}s backend "
          f"start); later calls: median {summary['later_call_median_s']:.3f}s "
          f"(max {summary['later_call_max_s']:.3f}s, {len(later_all)} calls)")

    mealpy: dict = {"available": False}
    if args.no_mealpy:
        mealpy["skipped"] = "--no-mealpy"
        print("mealpy comparison skipped (--no-mealpy)")
    elif not MEALPY_PYTHON.exists():
        mealpy["skipped"] = f"no {MEALPY_PYTHON.relative_to(ROOT)} (see benchmarks.woa_functions)"
        print(f"mealpy comparison skipped: {mealpy['skipped']}")
    else:
        runs = [run_mealpy(["F1"], 1, WHALES, ITERATIONS) for _ in range(n_mealpy)]
        walls = [r["F1"]["wall_s"] for r in runs]
        mealpy = {"available": True, "version": runs[0]["mealpy_version"],
                  "numpy_version": runs[0]["numpy_version"], "single_call_s": walls,
                  "single_call_median_s": statistics.median(walls),
                  "best_fitness": [r["F1"]["final"][0] for r in runs]}
        print(f"mealpy {mealpy['version']} OriginalWOA single call: median "
              f"{mealpy['single_call_median_s']:.2f}s over {n_mealpy} runs (best fitness "
              f"{mealpy['best_fitness'][0]:.3g}; optimize seed 0: "
              f"{summary['best_fitness_seed0']:.3g})")
        summary["mealpy_over_later_call"] = (mealpy["single_call_median_s"]
                                             / summary["later_call_median_s"])
        summary["mealpy_over_first_call_warm"] = (mealpy["single_call_median_s"]
                                                  / summary["first_call_warm_cache_s"])

    machine["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    machine["under_load"] = max(machine["loadavg_start"][0], machine["loadavg_end"][0]) > 1.5
    acceptance = {
        f"later_call_median_le_{LIMIT_LATER_S}s":
            summary["later_call_median_s"] <= LIMIT_LATER_S,
        f"first_call_warm_cache_le_{LIMIT_FIRST_WARM_S}s":
            summary["first_call_warm_cache_s"] <= LIMIT_FIRST_WARM_S,
    }
    print("acceptance: " + ", ".join(f"{k} {'yes' if v else 'NO'}" for k, v in acceptance.items())
          + f" (load {machine['loadavg_start'][0]} -> {machine['loadavg_end'][0]} on "
          f"{machine['cpu_count']} cpus)")
    result = {"benchmark": "optimize_calls", "config": cfg, "machine": machine,
              "summary": summary, "acceptance": acceptance, "mealpy": mealpy,
              "processes": procs,
              "notes": NOTES}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text(result, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
