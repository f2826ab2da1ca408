"""WOA's position bias: F1-F13 plain, shifted and shifted+rotated through `optimize()`, and
where each optimiser puts its points on a flat or pure-noise fitness.

    python -m benchmarks.woa_shifted              # full: 13 functions, 5 seeds, 30 x 100
    python -m benchmarks.woa_shifted --quick      # F1 F9, 2 seeds, 30 x 20 (~1 min)
    python -m benchmarks.woa_shifted --seeds 10   # more seeds

Part 1. For each function, its plain form (the classic F-function: optimum at the origin of
its box [-100, 100]^30 etc., i.e. at the box centre), its shifted form (the optimum at a
random point of the box's inner 80 %, one per seed: `woa_jax.testfunctions.shifted`) and its
shifted+rotated form (also a random rotation), each optimiser runs `optimize()` over the
function's own box as a `SearchSpace` of Uniform dimensions, as a user would: WOA (reference
and per_dimension variants, and the reference with `encoding="centred"`), random search,
PSO and CMA-ES (evosax), N whales x T iterations each, the same seeds (paired: iteration 0
and the fitness keys are shared). Figures: the median and IQR over seeds of the best value.
All runs use the host path (`backend="host"`): the problem changes with the seed, and the
jax path would compile a new run per problem; it is the same algorithm with the same keys
(the JSON records one run on both paths). Beside them, "WOA raw box": the reference variant
run directly in the function's box (`make_params(lower, upper)`, as the reference code and
`benchmarks.woa_functions` do), whose origin is the box centre.

Part 2 (the bias diagnostic). On a flat fitness (all zeros) and on pure noise (uniform per
evaluation), in the 5-D `search_space("wide")` space at the paper's budget (8 x 10), per optimiser:
a histogram per dimension (10 bins over the unit box) of all evaluated points and of the
final leader, and the share of evaluated points within 1 % of each bound (a uniform search:
1 % each). Writes benchmarks/results/woa_shifted.json, .md and .png (or --out).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from benchmarks.woa_functions import ROOT, _machine
from woa_jax.experiment.runstore import json_text

OPTIMIZERS = {  # label -> optimize() keywords
    "woa": {"optimizer": "woa", "variant": "reference"},
    "woa_per_dim": {"optimizer": "woa", "variant": "per_dimension"},
    "woa_centred": {"optimizer": "woa", "variant": "reference", "encoding": "centred"},
    "random": {"optimizer": "random"},
    "pso": {"optimizer": "pso"},
    "cma_es": {"optimizer": "cma_es"},
}
FORMS = ("plain", "shifted", "shifted_rotated")
ROTATION_INVARIANT = ("F1", "F6")  # spheres (F6's reference form has no floor): rotating is moot
FULL = tuple(f"F{i}" for i in range(1, 14))
QUICK = ("F1", "F9")
BINS = 10


def problem(name: str, form: str, seed: int):
    """The function of this form and seed (its optimum moves with the seed when shifted)."""
    from woa_jax import testfunctions as tf

    if form == "plain":
        return tf.get(name)
    return tf.shifted(name, seed, rotate=form == "shifted_rotated")


def forms_of(name: str) -> tuple[str, ...]:
    """F8 has no shifted form; the spheres F1 and F6 no rotated one."""
    from woa_jax import testfunctions as tf

    if name not in tf.SHIFTABLE:
        return ("plain",)
    return FORMS[:2] if name in ROTATION_INVARIANT else FORMS


_EVAL: dict = {}


def evaluator(name: str):
    """One jitted evaluation per function: (values, shift, rotation, key) -> [N] (minimise)."""
    if name in _EVAL:
        return _EVAL[name]
    import jax
    import jax.numpy as jnp

    from woa_jax import testfunctions as tf

    base = tf.get(name)
    names = [f"x{i}" for i in range(base.dim)]

    @jax.jit
    def ev(values, shift, rotation, key):
        x = jnp.stack([values[n] for n in names], axis=-1)
        if shift is None:
            return base(x, key)
        return tf.shifted_eval(base, x, shift, rotation, key)

    _EVAL[name] = ev
    return ev


def space_of(fn):
    """The function's box as a SearchSpace of Uniform dimensions x0, x1, ..."""
    from woa_jax.space import SearchSpace, Uniform

    return SearchSpace({f"x{i}": Uniform(lo, hi)
                        for i, (lo, hi) in enumerate(zip(fn.lower, fn.upper, strict=True))})


def fitness_of(name: str, fn):
    """A fitness for optimize(..., fitness_with_key=True, maximize=False)."""
    ev = evaluator(name)
    shift = getattr(fn, "shift", None)
    shift = None if shift is None else np.asarray(shift, np.float32)
    rot = getattr(fn, "rotation", None)
    rot = None if rot is None else np.asarray(rot, np.float32)
    return lambda key, values: ev(values, shift, rot, key)


def run_optimize(name: str, form: str, seed: int, label: str, n: int, t: int,
                 backend: str = "host") -> float:
    """Best value of one optimize() run."""
    from woa_jax import optimize

    fn = problem(name, form, seed)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = optimize(fitness_of(name, fn), space_of(fn), n_whales=n, n_iterations=t,
                     seed=seed, maximize=False, backend=backend, fitness_with_key=True,
                     **OPTIMIZERS[label])
    return float(r.best_fitness)


def raw_box(name: str, forms: tuple[str, ...], seeds: list[int], n: int, t: int) -> dict:
    """WOA (reference) in the function's own box, vmapped over seeds: form -> finals."""
    import jax
    import jax.numpy as jnp

    from woa_jax import testfunctions as tf
    from woa_jax import woa
    from woa_jax.search import run_jax

    base = tf.get(name)
    params = woa.make_params(base.lower, base.upper, n_whales=n, n_iterations=t)
    keys = jnp.stack([jax.random.PRNGKey(s) for s in seeds])
    out = {}
    for form in forms:
        fns = [problem(name, form, s) for s in seeds]
        if form == "plain":
            def one(key):
                return run_jax(key, lambda k, x: base(x, k), params,
                               fitness_with_key=True)[0].leader_score
            finals = jax.jit(jax.vmap(one))(keys)
        else:
            shifts = jnp.asarray(np.stack([f.shift for f in fns]), jnp.float32)
            rots = jnp.asarray(np.stack([f.rotation if f.rotation is not None
                                         else np.eye(base.dim) for f in fns]), jnp.float32)
            rotate = form == "shifted_rotated"

            def one(key, o, r, rotate=rotate):
                fit = lambda k, x: tf.shifted_eval(base, x, o, r if rotate else None, k)  # noqa: E731
                return run_jax(key, fit, params, fitness_with_key=True)[0].leader_score
            finals = jax.jit(jax.vmap(one))(keys, shifts, rots)
        out[form] = np.asarray(finals, np.float64).tolist()
    return out


def summary(finals: list[float]) -> dict:
    """Median, quartiles, min and max over seeds."""
    a = np.asarray(finals, np.float64)
    q25, med, q75 = np.percentile(a, [25, 50, 75])
    return {"median": float(med), "q25": float(q25), "q75": float(q75),
            "min": float(a.min()), "max": float(a.max()), "finals": a.tolist()}


def part1(functions, seeds, n, t) -> dict:
    """Every (function, form, optimiser) over the seeds, and the raw-box WOA."""
    rows: dict = {}
    for name in functions:
        t0 = time.perf_counter()
        rows[name] = {}
        raw = raw_box(name, forms_of(name), seeds, n, t)
        for form in forms_of(name):
            row = {label: summary([run_optimize(name, form, s, label, n, t) for s in seeds])
                   for label in OPTIMIZERS}
            row["woa_raw_box"] = summary(raw[form])
            rows[name][form] = row
        print(f"{name:>4} {time.perf_counter() - t0:6.1f}s  " + "  ".join(
            f"{form}: woa {rows[name][form]['woa']['median']:.3g} raw "
            f"{rows[name][form]['woa_raw_box']['median']:.3g} random "
            f"{rows[name][form]['random']['median']:.3g}" for form in forms_of(name)),
            flush=True)
    return rows


def path_check(seed: int, n: int, t: int) -> dict:
    """One run (F9 shifted+rotated) on the jax and the host path: the same algorithm."""
    jax_best = run_optimize("F9", "shifted_rotated", seed, "woa", n, t, backend="jax")
    host_best = run_optimize("F9", "shifted_rotated", seed, "woa", n, t, backend="host")
    return {"function": "F9-shifted-rotated", "seed": seed, "jax": jax_best, "host": host_best,
            "rel_diff": abs(jax_best - host_best) / max(abs(jax_best), 1e-30)}


def diagnostic(seeds: list[int], n: int, t: int) -> dict:
    """Flat and pure-noise fitness in search_space("wide"): where each optimiser's points lie."""
    import jax
    import jax.numpy as jnp

    from woa_jax import optimize
    from woa_jax.experiment.hparams import search_space

    space = search_space("wide")

    def flat(values):
        return np.zeros(np.asarray(values["gamma"]).shape, np.float32)

    def noise(key, values):
        return jax.random.uniform(key, jnp.shape(values["gamma"]))

    out: dict = {"space": "wide", "names": list(space.names), "n_whales": n,
                 "n_iterations": t, "seeds": seeds, "bins": BINS}
    for fit_name, fit, with_key in (("flat", flat, False), ("noise", noise, True)):
        out[fit_name] = {}
        for label, kw in OPTIMIZERS.items():
            pts, leaders = [], []
            for s in seeds:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    r = optimize(fit, space, n_whales=n, n_iterations=t, seed=s,
                                 maximize=False, backend="host", fitness_with_key=with_key,
                                 **kw)
                pts.append(r.history.positions.reshape(-1, space.n_dims))
                leaders.append(r.best_position)
            out[fit_name][label] = bias_stats(space, np.concatenate(pts), np.stack(leaders))
    return out


def bias_stats(space, points: np.ndarray, leaders: np.ndarray) -> dict:
    """Histograms per dimension (BINS bins over [0, 1]) and the bound shares."""
    edges = np.linspace(0.0, 1.0, BINS + 1)
    hist = lambda a: [np.histogram(a[:, j], edges)[0].tolist() for j in range(a.shape[1])]  # noqa: E731
    share = space.bound_share(points)
    at = [any(space.at_bound(x).values()) for x in leaders]  # optimize()'s BoundWarning
    return {"warning_rate": float(np.mean(at)), "n_points": int(points.shape[0]),
            "hist_points": hist(points), "hist_leader": hist(leaders), "bound_share": share,
            "lower_mean": float(np.mean([v["lower"] for v in share.values()])),
            "upper_mean": float(np.mean([v["upper"] for v in share.values()])),
            "leader_bound_share": space.bound_share(leaders)}


def _cell(s: dict) -> str:
    return f"{s['median']:.3g} [{s['q25']:.2g}, {s['q75']:.2g}]"


def markdown(rows: dict, diag: dict, cfg: dict) -> str:
    """The README / notes tables."""
    labels = [*OPTIMIZERS, "woa_raw_box"]
    lines = [f"Best value (minimised) after {cfg['whales']} x {cfg['iterations']} through "
             f"`optimize()` (host path), median [IQR] over seeds {cfg['seeds']}; "
             "`woa_raw_box`: WOA in the function's own box (not through optimize()).", "",
             "| F | form | optimum | " + " | ".join(labels) + " |",
             "|---|---|---|" + "---|" * len(labels)]
    from woa_jax import testfunctions as tf

    for name, forms in rows.items():
        for form, row in forms.items():
            lines.append(f"| {name} | {form} | {tf.get(name).optimum:.4g} | "
                         + " | ".join(_cell(row[k]) for k in labels) + " |")
    lines += ["", "Wins (lowest median of the six optimize() optimisers; ties shared):", ""]
    lines += ["| form | " + " | ".join(OPTIMIZERS) + " |", "|---|" + "---|" * len(OPTIMIZERS)]
    for form in FORMS:
        wins = dict.fromkeys(OPTIMIZERS, 0)
        for forms in rows.values():
            if form in forms:
                best = min(forms[form][k]["median"] for k in OPTIMIZERS)
                for k in OPTIMIZERS:
                    wins[k] += forms[form][k]["median"] == best
        lines.append(f"| {form} | " + " | ".join(str(wins[k]) for k in OPTIMIZERS) + " |")
    lines += ["", f"Bias diagnostic: {diag['n_whales']} x {diag['n_iterations']} in "
              f"`search_space(\"{diag['space']}\")`, {len(diag['seeds'])} seeds; share of all "
              "evaluated points within 1 % of the lower / upper bound (mean over the 5 "
              "dimensions; uniform: 1 % / 1 %), the share of final leaders there, and the "
              "share of runs whose best point lies within 1 % of a bound in some dimension "
              "(optimize()'s BoundWarning; uniform: 1 - 0.98^5 = 9.6 %).", "",
              "| fitness | optimiser | points at lower | points at upper | leaders at lower "
              "| leaders at upper | runs warned | points per bin, dim 0 (bins 0-9) |",
              "|---|---|---|---|---|---|---|---|"]
    for fit in ("flat", "noise"):
        for k, d in diag[fit].items():
            lo = np.mean([v["lower"] for v in d["leader_bound_share"].values()])
            hi = np.mean([v["upper"] for v in d["leader_bound_share"].values()])
            lines.append(f"| {fit} | {k} | {100 * d['lower_mean']:.1f} % | "
                         f"{100 * d['upper_mean']:.1f} % | {100 * lo:.0f} % | {100 * hi:.0f} % | "
                         f"{100 * d['warning_rate']:.0f} % | "
                         + " ".join(str(c) for c in d["hist_points"][0]) + " |")
    return "\n".join(lines) + "\n"


def plot(diag: dict, path: Path) -> None:
    """Histograms of the evaluated points per dimension, one panel per fitness x optimiser."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = list(OPTIMIZERS)
    fig, axes = plt.subplots(2, len(labels), figsize=(3 * len(labels), 5.5), sharey="row")
    centres = (np.arange(BINS) + 0.5) / BINS
    for i, fit in enumerate(("flat", "noise")):
        for j, k in enumerate(labels):
            ax = axes[i, j]
            d = diag[fit][k]
            for dim, h in enumerate(d["hist_points"]):
                ax.step(centres, np.asarray(h) / d["n_points"], where="mid",
                        label=diag["names"][dim])
            ax.axhline(1 / BINS, color="grey", lw=0.8, ls="--")
            ax.set_title(f"{k}, {fit}", fontsize=9)
            ax.set_xlabel("unit-box coordinate")
        axes[i, 0].set_ylabel("share of evaluated points")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Where the points lie: {diag['n_whales']} x {diag['n_iterations']}, "
                 f"{len(diag['seeds'])} seeds (dashed: uniform)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Entry point (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="F1 F9, 2 seeds, 30 x 20")
    ap.add_argument("--seeds", type=int, default=None, help="seeds 0 .. S-1 (default 5; quick 2)")
    ap.add_argument("--whales", type=int, default=30)
    ap.add_argument("--iterations", type=int, default=None, help="default 100 (quick 20)")
    ap.add_argument("--functions", default=None, help="comma-separated, e.g. F1,F9")
    ap.add_argument("--diag-seeds", type=int, default=None, help="default 50 (quick 10)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "woa_shifted.json"))
    args = ap.parse_args(argv)
    seeds = list(range(args.seeds or (2 if args.quick else 5)))
    iters = args.iterations or (20 if args.quick else 100)
    functions = ([f.strip() for f in args.functions.split(",")] if args.functions
                 else list(QUICK if args.quick else FULL))
    diag_seeds = list(range(args.diag_seeds or (10 if args.quick else 50)))
    cfg = {"seeds": seeds, "whales": args.whales, "iterations": iters, "quick": args.quick,
           "functions": functions, "forms": list(FORMS), "optimizers": OPTIMIZERS,
           "diag_seeds": len(diag_seeds), "diag_budget": [8, 10],
           "command": "python -m benchmarks.woa_shifted " + " ".join(argv or sys.argv[1:])}
    machine = _machine()
    print(f"machine: {machine['cpu_count']} cpus, jax {machine['jax_version']}, "
          f"load {machine['loadavg_start']}", flush=True)
    t0 = time.perf_counter()
    rows = part1(functions, seeds, args.whales, iters)
    t1 = time.perf_counter()
    check = path_check(seeds[0], args.whales, iters)
    print(f"jax vs host path (F9 shifted+rotated, seed {seeds[0]}): {check['jax']:.6g} vs "
          f"{check['host']:.6g}", flush=True)
    diag = diagnostic(diag_seeds, 8, 10)
    t2 = time.perf_counter()
    machine["loadavg_end"] = [round(v, 2) for v in os.getloadavg()]
    md = markdown(rows, diag, cfg)
    print()
    print(md)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {"benchmark": "woa_shifted", "config": cfg, "machine": machine,
              "wall_s": {"functions": t1 - t0, "diagnostic": t2 - t1}, "functions": rows,
              "path_check": check, "diagnostic": diag, "markdown": md}
    out.write_text(json_text(result, indent=1) + "\n")
    out.with_suffix(".md").write_text(f"`{cfg['command']}`\n\n" + md)
    plot(diag, out.with_suffix(".png"))
    print(f"wrote {out}, {out.with_suffix('.md')}, {out.with_suffix('.png')} "
          f"({t2 - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
