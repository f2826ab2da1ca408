"""The run's records: one per whale training, the search summary and the final stage's
summary, as written to the run dir's JSON files."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ddpg_jax.config import HP_NAMES
from woa_jax.experiment.config import ExperimentConfig


def records_from_results(iteration: int, eid: str, values: dict[str, Any],
                         res: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """One JSON-ready record per whale: hyperparameters, fitness, status, learning curves."""
    recs = []
    n = len(res["fitness"])
    for i in range(n):
        m = np.asarray(res["episode_mask"][i], bool)
        curve = lambda k: np.asarray(res[k][i])[m].tolist()  # noqa: E731, B023
        hp = {k: (int(values[k][i]) if k == "batch_size" else float(values[k][i]))
              for k in HP_NAMES}
        recs.append({
            "iteration": iteration, "whale": i, "eval_id": eid, "hparams": hp,
            "fitness": float(res["fitness"][i]), "status": str(res["status"][i]),
            "episodes": int(res["episodes"][i]), "env_steps": int(res["steps"][i]),
            "updates": int(res["updates"][i]),
            "episode_reward": curve("episode_reward"), "episode_steps": curve("episode_steps"),
            "episode_distance": curve("episode_distance"),
            "episode_critic_loss": curve("episode_critic_loss"),
            "episode_actor_loss": curve("episode_actor_loss"),
        })
        if "retries" in res:  # the Ray executor: reruns of the whale's task
            recs[-1]["retries"] = int(res["retries"][i])
    return recs


CURVES = ("episode_reward", "episode_steps", "episode_distance", "episode_critic_loss",
          "episode_actor_loss")


def _nan(v: Any, none: float = math.nan) -> Any:
    return none if v is None else v


def _nans(xs: list[Any]) -> list[Any]:
    return [_nan(x) for x in xs]


def record_from_json(r: dict[str, Any]) -> dict[str, Any]:
    """A whale record read from strict JSON, its NaN (written as null) restored."""
    return {**r, "fitness": _nan(r["fitness"]), **{k: _nans(r[k]) for k in CURVES if k in r}}


def search_from_json(s: dict[str, Any]) -> dict[str, Any]:
    """A search summary read from strict JSON: NaN fitness and the -inf best of an iteration
    without a finite fitness restored."""
    its = [{**it, "fitness": _nans(it["fitness"]), "best_so_far": _nan(it["best_so_far"],
                                                                        -math.inf)}
           for it in s["iterations"]]
    return {**s, "best_fitness": _nan(s["best_fitness"]), "iterations": its}


def final_from_json(f: dict[str, Any]) -> dict[str, Any]:
    """A final-stage summary read from strict JSON, its NaN restored."""
    out = {}
    for which, v in f.items():
        runs = []
        for run in v["runs"]:
            run = {**run, "train": record_from_json(run["train"])}
            for key in ("validation", "train_track_drive"):
                if key in run:
                    run[key] = {k: _nans(x) for k, x in run[key].items()}
            runs.append(run)
        out[which] = {**v, "runs": runs}
    return out


def _best_record(records: list[dict[str, Any]], best: dict[str, Any] | None) -> dict[str, Any]:
    """The record of the optimiser's leader (matching values), else the highest fitness."""
    def fit(r: dict) -> float:
        return r["fitness"] if np.isfinite(r["fitness"]) else -np.inf

    if best is not None:
        same = [r for r in records if all(
            np.isclose(r["hparams"][n], best[n], rtol=1e-5, atol=0) for n in HP_NAMES)]
        if same:
            return max(same, key=fit)
    return max(records, key=fit)


def search_summary(result: Any, records: list[dict[str, Any]], space: Any) -> dict[str, Any]:
    """Best point, at-bound flags, bounds and per-iteration positions/fitness for the report."""
    its: dict[int, list[dict]] = {}
    for r in records:
        its.setdefault(r["iteration"], []).append(r)
    iterations, best_so_far = [], -np.inf
    for t in sorted(its):
        rs = sorted(its[t], key=lambda r: r["whale"])
        fit = [r["fitness"] for r in rs]
        fin = [f for f in fit if np.isfinite(f)]
        best_so_far = max([best_so_far, *fin])
        iterations.append({"iteration": t, "fitness": fit, "best_so_far": best_so_far,
                           "values": {n: [r["hparams"][n] for r in rs] for n in HP_NAMES}})
    best_values = _result_best_values(result)
    rb = _best_record(records, best_values)
    best_values = best_values or rb["hparams"]
    at_bound = _result_at_bound(result, space, best_values)
    points = getattr(getattr(result, "history", None), "positions", None)  # unit box [T, N, D]
    if points is None:
        points = space.encode({n: np.asarray([r["hparams"][n] for r in records], float)
                               for n in HP_NAMES})
    return {
        "best_values": best_values,
        "best_fitness": float(getattr(result, "best_fitness", rb["fitness"])),
        "best_iteration": rb["iteration"], "best_whale": rb["whale"],
        "n_evaluations": int(getattr(result, "n_evaluations", len(records))),
        "warning": getattr(result, "warning", None),
        "at_bound": at_bound,
        "bound_share": space.bound_share(points),  # of all evaluated points (1 % of the box)
        "bounds": {d["name"]: [d["lo"], d["hi"]] for d in space.describe()},
        "space": space.describe(),
        "iterations": iterations,
    }


def _result_best_values(result: Any) -> dict[str, Any] | None:
    for attr in ("best_values", "best", "best_params"):
        v = getattr(result, attr, None)
        if isinstance(v, dict):
            return {n: (int(np.asarray(v[n])) if n == "batch_size" else float(np.asarray(v[n])))
                    for n in HP_NAMES}
    return None


def _result_at_bound(result: Any, space: Any, best_values: dict[str, Any]) -> dict[str, bool]:
    v = getattr(result, "at_bound", None)
    if isinstance(v, dict):
        return {n: bool(v[n]) for n in HP_NAMES}
    if v is not None:
        return {n: bool(x) for n, x in zip(HP_NAMES, np.asarray(v).tolist(), strict=True)}
    unit = space.encode({n: np.asarray(best_values[n], float) for n in HP_NAMES})
    return space.at_bound(unit)


EPISODE_KEYS = ("episode_reward", "episode_steps", "episode_distance", "mean_reward_per_step")


def final_summary(values: dict[str, np.ndarray], res: dict[str, np.ndarray],
                  val: dict[str, np.ndarray], s: int,
                  drive: dict[str, np.ndarray] | None = None) -> dict[str, Any]:
    """Per set (optimised, reference): hyperparameters and, per seed, training, validation
    and (``drive``) the greedy episode on the training track."""
    recs = records_from_results(-1, "final", values, res)
    out: dict[str, Any] = {}
    for j, which in enumerate(("optimised", "reference")):
        runs = []
        for seed in range(s):
            lane = j * s + seed
            run = {"seed": seed, "lane": lane, "train": recs[lane],
                   "validation": {k: np.asarray(val[k][lane]).tolist() for k in EPISODE_KEYS}}
            if drive is not None:
                run["train_track_drive"] = {k: np.asarray(drive[k][lane]).tolist()
                                            for k in EPISODE_KEYS}
            runs.append(run)
        out[which] = {"hparams": recs[j * s]["hparams"], "runs": runs}
    return out


def seeds_info(cfg: ExperimentConfig) -> dict[str, str]:
    """How every random stream derives from the master seed (for the report)."""
    return {
        "master seed": str(cfg.seed),
        "WOA": f"optimize(seed={cfg.seed}); each iteration's training key comes from the "
        "optimiser's key stream (fitness_with_key=True), split per whale by the trainer",
        "final trainings": f"jax.random.split(fold_in(key({cfg.seed}), 1), n_seeds); seed s of "
        "the optimised and of the reference set share key s",
        "validation": f"fold_in(key({cfg.seed}), 2)",
    }
