"""WOA on the 23 classic functions (30 whales, 500 iterations, 30 seeds vmapped) vs mealpy.

    python -m benchmarks.woa_functions            # full: 23 functions + mealpy on F1 F5 F9 F10
    python -m benchmarks.woa_functions --quick    # F1 F5 F9 F10, 5 seeds, 100 iterations

Prints mean, std and median of the final best fitness per function and the wall times, then
mealpy's `OriginalWOA` (same whales, iterations and seeds, run sequentially as mealpy runs)
against the JAX sweep on F1, F5, F9, F10: wall-time ratio and final fitness side by side.
Writes benchmarks/results/woa_functions.json (or --out).

mealpy 3.0.3 pins numpy <= 1.26, so it lives in its own venv, run as a subprocess of this
same file (`--mealpy-worker`, which imports only NumPy and mealpy):

    python -m venv .venv-mealpy && .venv-mealpy/bin/pip install mealpy==3.0.3

Without that venv (or with --no-mealpy) the comparison is skipped and says so.
jax and woa_jax are imported inside the functions that need them for the same reason.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from woa_jax.experiment.runstore import json_text

ROOT = Path(__file__).resolve().parents[1]
MEALPY_PYTHON = ROOT / ".venv-mealpy" / "bin" / "python"
COMPARE = ("F1", "F5", "F9", "F10")
ALL = tuple(f"F{i}" for i in range(1, 24))

NUMPY_FUNCTIONS = {  # the same definitions in NumPy, for mealpy (reference code)
    "F1": lambda x: float(np.sum(x**2)),
    "F5": lambda x: float(np.sum(100.0 * (x[1:] - x[:-1] ** 2) ** 2 + (x[:-1] - 1.0) ** 2)),
    "F9": lambda x: float(np.sum(x**2 - 10.0 * np.cos(2.0 * np.pi * x)) + 10.0 * x.size),
    "F10": lambda x: float(-20.0 * np.exp(-0.2 * np.sqrt(np.mean(x**2)))
                           - np.exp(np.mean(np.cos(2.0 * np.pi * x))) + 20.0 + np.e),
}
BOUNDS = {"F1": (-100.0, 100.0), "F5": (-30.0, 30.0), "F9": (-5.12, 5.12), "F10": (-32.0, 32.0)}


def _stats(x: np.ndarray) -> dict:
    return {"mean": float(np.mean(x)), "std": float(np.std(x, ddof=1)) if x.size > 1 else 0.0,
            "median": float(np.median(x)), "best": float(np.min(x)), "worst": float(np.max(x))}


def run_jax_function(name: str, n_seeds: int, n_whales: int, n_iter: int, repeats: int,
                     dtype: str = "float64") -> dict:
    """Compile once, then time `repeats` runs of the vmapped seed sweep of one function."""
    import jax

    from woa_jax import testfunctions, woa
    from woa_jax.search import make_run

    tf = testfunctions.get(name)
    params = woa.make_params(tf.lower, tf.upper, n_whales=n_whales, n_iterations=n_iter,
                             dtype=dtype)
    run = make_run(lambda key, x: tf(x, key), params, fitness_with_key=True)

    def sweep_fn(keys):
        # keep the final state and the convergence curve (leader score per iteration), as
        # mealpy keeps its global best per epoch; XLA drops the unused per-iteration positions
        state, trace = jax.vmap(run)(keys)
        return state, trace.leader_score

    sweep = jax.jit(sweep_fn)
    keys = jax.random.split(jax.random.PRNGKey(0), n_seeds)
    t0 = time.perf_counter()
    compiled = sweep.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    times = _time_sweep(compiled, keys, repeats)
    state, _ = compiled(keys)
    final = np.asarray(state.leader_score, np.float64)
    assert int(state.n_evaluations[0]) == n_whales * n_iter
    _COMPILED[name] = (compiled, keys)
    return {"function": name, "dim": tf.dim, "optimum": tf.optimum, **_stats(final),
            "final": final.tolist(), "compile_s": compile_s,
            "run_s_median": statistics.median(times), "run_s_all": times}


_COMPILED: dict = {}  # name -> (compiled sweep, keys), to re-time next to mealpy


def _time_sweep(compiled, keys, repeats: int) -> list[float]:
    import jax

    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(keys))
        times.append(time.perf_counter() - t0)
    return times


def mealpy_worker(functions: list[str], n_seeds: int, n_whales: int, n_iter: int) -> dict:
    """Run mealpy's OriginalWOA sequentially over seeds (inside the mealpy venv)."""
    import mealpy
    from mealpy import WOA, FloatVar

    out = {"mealpy_version": mealpy.__version__, "numpy_version": np.__version__}
    for name in functions:
        lo, hi = BOUNDS[name]
        finals = []
        t0 = time.perf_counter()
        for seed in range(n_seeds):
            problem = {"obj_func": NUMPY_FUNCTIONS[name], "minmax": "min", "log_to": None,
                       "bounds": FloatVar(lb=[lo] * 30, ub=[hi] * 30)}
            model = WOA.OriginalWOA(epoch=n_iter, pop_size=n_whales)
            best = model.solve(problem, seed=seed)
            finals.append(float(best.target.fitness))
        out[name] = {"wall_s": time.perf_counter() - t0, "final": finals}
    return out


def run_mealpy(functions, n_seeds, n_whales, n_iter) -> dict | None:
    """The mealpy sweep in its own venv (subprocess); None when that venv is missing."""
    if not MEALPY_PYTHON.exists():
        return None
    cmd = [str(MEALPY_PYTHON), str(Path(__file__).resolve()), "--mealpy-worker",
           "--functions", ",".join(functions), "--seeds", str(n_seeds),
           "--whales", str(n_whales), "--iterations", str(n_iter)]
    res = subprocess.run(cmd, capture_output=True, text=True, check=False, timeout=3600)
    if res.returncode != 0:
        raise RuntimeError(f"mealpy worker failed:\n{res.stderr[-3000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def compare_interleaved(names, jax_rows, seeds, whales, iters, repeats) -> dict | None:
    """Per function: time the JAX sweep, run mealpy's sweep, time the JAX sweep again.

    The machine is shared, so the JAX time used for the ratio is the median of the runs
    just before and just after mealpy's (`jax_rows[name]["run_s_cmp"]`).
    """
    if not names or not MEALPY_PYTHON.exists():
        return None
    out: dict = {}
    for name in names:
        compiled, keys = _COMPILED[name]
        before = _time_sweep(compiled, keys, repeats)
        res = run_mealpy([name], seeds, whales, iters)
        after = _time_sweep(compiled, keys, repeats)
        out.update(res)
        jax_rows[name]["run_s_cmp_all"] = before + after
        jax_rows[name]["run_s_cmp"] = statistics.median(before + after)
    return out


def _machine() -> dict:
    import jax

    load = os.getloadavg()
    return {"cpu_count": os.cpu_count(), "jax_version": jax.__version__,
            "jax_backend": jax.default_backend(), "python": platform.python_version(),
            "platform": platform.platform(), "date": dt.datetime.now(dt.UTC).isoformat(),
            "loadavg_start": [round(v, 2) for v in load]}


def compare(jax_rows: dict, mealpy: dict) -> list[dict]:
    """Wall-time ratio and final fitness side by side (and a one-sided rank test)."""
    from scipy import stats

    rows = []
    for name in COMPARE:
        if name not in mealpy or name not in jax_rows:
            continue
        j, m = jax_rows[name], mealpy[name]
        mf = np.asarray(m["final"])
        jf = np.asarray(j["final"])
        j_s = j.get("run_s_cmp", j["run_s_median"])
        rows.append({
            "function": name,
            "jax_run_s": j_s, "jax_compile_s": j["compile_s"],
            "mealpy_s": m["wall_s"],
            "speedup_run": m["wall_s"] / j_s,
            "speedup_incl_compile": m["wall_s"] / (j_s + j["compile_s"]),
            "jax": _stats(jf), "mealpy": _stats(mf),
            # small p: JAX's finals are larger (worse) than mealpy's
            "p_jax_worse": float(stats.mannwhitneyu(jf, mf, alternative="greater").pvalue),
        })
    return rows


def markdown(jax_rows: dict, cmp_rows: list[dict], cfg: dict) -> str:
    """Result tables for the README / closing note."""
    lines = [f"WOA (reference variant), {cfg['whales']} whales, {cfg['iterations']} iterations, "
             f"{cfg['seeds']} seeds vmapped, {cfg['dtype']}; final best fitness (minimised).",
             "",
             "| function | dim | optimum | mean | std | median | run s | compile s |",
             "|---|---|---|---|---|---|---|---|"]
    for r in jax_rows.values():
        lines.append(f"| {r['function']} | {r['dim']} | {r['optimum']:.5g} | {r['mean']:.4g} | "
                     f"{r['std']:.3g} | {r['median']:.4g} | {r['run_s_median']:.3f} | "
                     f"{r['compile_s']:.2f} |")
    if cmp_rows:
        lines += ["", f"Against mealpy OriginalWOA ({cfg['seeds']} seeds, sequential):", "",
                  "| function | JAX median | mealpy median | JAX s | mealpy s | speed-up "
                  "(run) | speed-up (incl. compile) | p(JAX worse) |",
                  "|---|---|---|---|---|---|---|---|"]
        for c in cmp_rows:
            lines.append(
                f"| {c['function']} | {c['jax']['median']:.4g} | {c['mealpy']['median']:.4g} | "
                f"{c['jax_run_s']:.3f} | {c['mealpy_s']:.1f} | {c['speedup_run']:.0f}x | "
                f"{c['speedup_incl_compile']:.2g}x | {c['p_jax_worse']:.3g} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="F1 F5 F9 F10, 5 seeds, 100 iters")
    ap.add_argument("--seeds", type=int, default=None)
    ap.add_argument("--whales", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of each JAX sweep")
    ap.add_argument("--functions", default=None, help="comma-separated, e.g. F1,F9")
    ap.add_argument("--no-mealpy", action="store_true")
    ap.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                    help="float64 (default) matches the reference code's and mealpy's doubles")
    ap.add_argument("--mealpy-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "woa_functions.json"))
    args = ap.parse_args(argv)
    seeds = args.seeds or (5 if args.quick else 30)
    iters = args.iterations or (100 if args.quick else 500)
    if args.functions:
        functions = [f.strip() for f in args.functions.split(",")]
    else:
        functions = list(COMPARE if args.quick else ALL)
    if args.mealpy_worker:
        print(json.dumps(mealpy_worker(functions, seeds, args.whales, iters)))
        return 0

    if args.dtype == "float64":
        import jax

        jax.config.update("jax_enable_x64", True)
    cfg = {"seeds": seeds, "whales": args.whales, "iterations": iters, "quick": args.quick,
           "repeats": args.repeats, "dtype": args.dtype}
    machine = _machine()
    print(f"machine: {machine['cpu_count']} cpus, jax {machine['jax_version']}, "
          f"load {machine['loadavg_start']}")
    jax_rows = {}
    t_all = time.perf_counter()
    for name in functions:
        r = run_jax_function(name, seeds, args.whales, iters, args.repeats, args.dtype)
        jax_rows[name] = r
        print(f"{name:>4} dim {r['dim']:>2}  mean {r['mean']:<11.4g} std {r['std']:<10.3g} "
              f"median {r['median']:<11.4g} run {r['run_s_median']:.3f}s "
              f"compile {r['compile_s']:.2f}s")
    jax_total = time.perf_counter() - t_all
    print(f"JAX total wall time (compile + {args.repeats} timed runs each): {jax_total:.1f}s")

    mealpy = None
    if not args.no_mealpy:
        mealpy = compare_interleaved([n for n in COMPARE if n in functions], jax_rows, seeds,
                                     args.whales, iters, args.repeats)
        if mealpy is None:
            print(f"mealpy comparison skipped: no {MEALPY_PYTHON} (see module docstring)")
    cmp_rows = compare(jax_rows, mealpy) if mealpy else []
    for c in cmp_rows:
        print(f"{c['function']:>4} mealpy {c['mealpy_s']:.1f}s vs JAX {c['jax_run_s']:.3f}s: "
              f"{c['speedup_run']:.0f}x ({c['speedup_incl_compile']:.2g}x incl. compile); "
              f"median {c['jax']['median']:.4g} (JAX) vs {c['mealpy']['median']:.4g} (mealpy), "
              f"p(JAX worse) {c['p_jax_worse']:.3g}")
    if cmp_rows:
        tot_m = sum(c["mealpy_s"] for c in cmp_rows)
        tot_j = sum(c["jax_run_s"] for c in cmp_rows)
        tot_jc = tot_j + sum(c["jax_compile_s"] for c in cmp_rows)
        print(f"sweep total: mealpy {tot_m:.1f}s, JAX {tot_j:.3f}s run -> {tot_m / tot_j:.0f}x "
              f"({tot_m / tot_jc:.2g}x incl. compile)")
    machine["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    machine["under_load"] = max(machine["loadavg_start"][0], machine["loadavg_end"][0]) > 1.5
    md = markdown(jax_rows, cmp_rows, cfg)
    print()
    print(md)
    result = {"benchmark": "woa_functions", "config": cfg, "machine": machine,
              "jax": jax_rows, "jax_total_wall_s": jax_total,
              "mealpy": {k: v for k, v in (mealpy or {}).items() if not isinstance(v, dict)},
              "comparison": cmp_rows, "markdown": md,
              "notes": ("mealpy OriginalWOA differs from the reference code: shared r for A "
                        "and C, a fresh random point instead of a random whale, l in [-1, 1], "
                        "greedy replacement per whale, and one extra evaluation of the "
                        "initial population")}
    if mealpy:
        result["mealpy_finals"] = {k: v for k, v in mealpy.items() if isinstance(v, dict)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text(result, indent=1) + "\n")
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
