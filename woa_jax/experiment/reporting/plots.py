"""The run's figures as PNGs (matplotlib's object API: importing this module leaves the
user's backend alone): paper Figs. 4, 5 and 7, WOA convergence and
the whales' positions per iteration, all drawn from the run's `result.json` dict."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from ddpg_jax.config import HP_NAMES, REFERENCE_HP
from woa_jax.experiment.hparams import HP_LABELS
from woa_jax.experiment.reporting.report import SETS

COLORS = {"optimised": "tab:blue", "reference": "tab:orange"}
# Fig. 7's mean lines: the reference dashed with hollow squares on top, so that it shows where
# both sets score the same (e.g. every episode at the step cap)
MEAN_STYLE = {"optimised": dict(marker="o", ls="-", zorder=2),
              "reference": dict(marker="s", ls="--", mfc="none", ms=9, zorder=3)}
LOG_DIMS = ("actor_lr", "critic_lr", "tau")


def _figure(figsize: tuple[float, float], *grid: int) -> tuple[Figure, Any]:
    """A figure outside pyplot (no backend, no global figure list) and its axes."""
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*grid)


def _save(fig: Any, path: Path) -> None:
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def best_record(result: dict[str, Any]) -> dict[str, Any]:
    """The search's record of the best whale (highest finite fitness)."""
    b = result["search"]
    for r in result["records"]:
        if r["iteration"] == b["best_iteration"] and r["whale"] == b["best_whale"]:
            return r
    return max(result["records"], key=lambda r: r["fitness"])


def _curve(ax: Any, y: Any, label: str, ylabel: str, color: str = "tab:blue") -> None:
    y = np.asarray(y, float)
    x = np.arange(1, len(y) + 1)
    ax.plot(x, y, color=color, lw=1, alpha=0.6, label=label)
    if len(y) >= 10:
        w = max(len(y) // 20, 2)
        ax.plot(x[w - 1:], np.convolve(y, np.ones(w) / w, "valid"), color=color, lw=2,
                label=f"{label} (moving mean, {w})")
    ax.set_xlabel("training episode")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)


def fig4_fig5(result: dict[str, Any], out_dir: Path) -> None:
    """Figs. 4 and 5: the best whale's total reward and steps per training episode."""
    r = best_record(result)
    label = f"best whale (iteration {r['iteration']}, whale {r['whale']})"
    for name, key, ylabel in (
        ("fig4_train_reward.png", "episode_reward", "total reward per episode"),
        ("fig5_train_steps.png", "episode_steps", "steps per episode"),
    ):
        fig, ax = _figure((7, 4))
        _curve(ax, r[key], label, ylabel)
        ax.set_title(f"{ylabel}: best whale's training on {result['config']['train_track']}")
        _save(fig, out_dir / name)


def fig7(result: dict[str, Any], out_dir: Path) -> None:
    """Fig. 7: validation total reward and steps per episode, optimised vs reference.

    One thin line per training seed, the mean over seeds in bold.
    """
    fig, axes = _figure((11, 4), 1, 2)
    for ax, key, ylabel in ((axes[0], "episode_reward", "total reward"),
                            (axes[1], "episode_steps", "steps")):
        for which in SETS:
            runs = result["final"][which]["runs"]
            ys = np.asarray([r["validation"][key] for r in runs], float)
            x = np.arange(1, ys.shape[1] + 1)
            for y in ys:
                ax.plot(x, y, color=COLORS[which], lw=0.8, alpha=0.35)
            ax.plot(x, ys.mean(0), color=COLORS[which], lw=2, **MEAN_STYLE[which],
                    label=f"{which} (mean of {len(ys)} seed(s))")
        ax.set_xlabel("validation episode")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_ylabel(f"{ylabel} per episode")
        ax.set_title(f"{ylabel} on {result['config']['val_track']} (greedy)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save(fig, out_dir / "fig7_validation.png")


def convergence(result: dict[str, Any], out_dir: Path) -> None:
    """WOA convergence: best-so-far fitness, and each iteration's whales' fitness."""
    its = result["search"]["iterations"]
    name = result["config"].get("optimizer", "woa").upper()
    fig, ax = _figure((7, 4))
    for it in its:
        f = np.asarray(it["fitness"], float)
        f = np.where(np.isfinite(f), f, np.nan)
        ax.scatter(np.full(f.shape, it["iteration"]), f, s=14, color="gray", alpha=0.6)
    x = [it["iteration"] for it in its]
    ax.plot(x, [it["best_so_far"] for it in its], "o-", color="tab:red", label="best so far")
    ax.scatter([], [], s=14, color="gray", label="whales of the iteration")
    ax.set_xlabel(f"{name} iteration (0 = initial population)")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylabel("fitness (accumulated training reward)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{name} convergence")
    _save(fig, out_dir / "convergence.png")


def whale_positions(result: dict[str, Any], out_dir: Path) -> None:
    """Each whale's value of each hyperparameter per iteration, with the reference value."""
    its = result["search"]["iterations"]
    bounds = result["search"].get("bounds", {})
    fig, axes = _figure((16, 3.6), 1, len(HP_NAMES))
    for ax, n in zip(axes, HP_NAMES, strict=True):
        for it in its:
            v = np.asarray(it["values"][n], float)
            ax.scatter(np.full(v.shape, it["iteration"]), v, s=14, c=np.arange(len(v)),
                       cmap="viridis", vmin=0, vmax=max(len(v) - 1, 1))
        ax.axhline(REFERENCE_HP[n], color=COLORS["reference"], ls="--", lw=1, label="reference")
        best = result["search"]["best_values"][n]
        ax.axhline(best, color="tab:red", ls=":", lw=1.5, label="best")
        if n in bounds:
            for b in bounds[n]:
                ax.axhline(b, color="k", lw=0.6, alpha=0.5)
        if n in LOG_DIMS and all(np.all(np.asarray(it["values"][n]) > 0) for it in its):
            ax.set_yscale("log")
        ax.set_title(HP_LABELS[n])
        ax.set_xlabel("iteration")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Whales' positions per iteration (colour = whale; black lines = bounds)")
    _save(fig, out_dir / "whale_positions.png")


def write_figures(out_dir: Path, result: dict[str, Any]) -> list[Path]:
    """All five PNGs into out_dir; returns their paths."""
    fig4_fig5(result, out_dir)
    fig7(result, out_dir)
    convergence(result, out_dir)
    whale_positions(result, out_dir)
    names = ("fig4_train_reward.png", "fig5_train_steps.png", "fig7_validation.png",
             "convergence.png", "whale_positions.png")
    return [out_dir / n for n in names]
