"""Saved agents driven greedily on the JAX car and in real TORCS, side by side.

    python -m benchmarks.agent_transfer [--quick] [AGENT.agent.msgpack ...]

For every whale of every agent file (``ddpg_jax.checkpoint.save_agent``; default: all of
``benchmarks/results/agents/``), one greedy episode from the start line of Aalborg and of
Alpine-1 in each backend (the paper's episode rules, up to 10,000 steps; TORCS in lockstep,
so both are deterministic). Issue 16's question: does what a whale learned on the JAX car
hold in TORCS? Needs ``python -m torcs_bridge.install``. ``--quick``: the first file, 2,000
steps. Writes ``benchmarks/results/agent_transfer.json`` (``agents``: file, whale, and per
track and backend the distance in metres, the lap flag and the reward).
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path

from benchmarks.learning import car_options, greedy, torcs_greedy
from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results"
TRACKS = ("aalborg", "alpine-1")


def agent_files(given: list, quick: bool, max_steps: int | None) -> tuple[list[Path], int]:
    """The agent files to drive (given, or all saved ones; --quick: the first) and the step
    cap (default 10,000; --quick 2,000); exits naming a missing file."""
    files = [Path(a) for a in given] or sorted((RESULTS / "agents").glob("*.agent.msgpack"))
    if not files:
        raise SystemExit("no agent files: pass some, or save some with "
                         "python -m benchmarks.learning --save-agents")
    for f in files:
        if not f.is_file():
            raise SystemExit(f"agent file not found: {f}")
    return (files[:1] if quick else files), max_steps or (2_000 if quick else 10_000)


def write_results(out: Path, payload: dict, title: str, table: str) -> None:
    """A saved-agents benchmark's JSON (``payload``) and its table as ``.md`` under
    ``# title``; prints the table and where both went."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text(payload, indent=1) + "\n")
    out.with_suffix(".md").write_text(f"# {title}\n\n" + table)
    print(table)
    print(f"wrote {out} and {out.with_suffix('.md')}")


def drive(path: Path, max_steps: int, env_kw: dict | None = None) -> list[dict]:
    """Every whale of one agent file on both tracks and both backends (``env_kw``: car
    options of both backends, e.g. the gearbox's hysteresis; None: those the file records
    of its training)."""
    from ddpg_jax.checkpoint import load_agent

    ag = load_agent(path)
    env_kw = ag.env_options() if env_kw is None else env_kw
    rows: list[dict] = []
    res = {(b, t): (greedy if b == "jaxsim" else torcs_greedy)(ag.actor, ag.config, t,
                                                                 env_kw or {}, max_steps)
           for b in ("jaxsim", "torcs") for t in TRACKS}
    n = len(res[("jaxsim", "aalborg")]["distance_m"])
    for i in range(n):
        row: dict = {"file": path.name, "whale": i, "max_steps": max_steps, "env": env_kw}
        for (b, t), r in res.items():
            key = f"{b}_{t.replace('-1', '')}"
            row[f"{key}_distance_m"] = round(float(r["distance_m"][i]), 1)
            row[f"{key}_lap"] = bool(r["lap"][i])
            row[f"{key}_reward"] = round(float(r["reward"][i]), 1)
        rows.append(row)
        print(f"{path.name} #{i}: Aalborg JAX {row['jaxsim_aalborg_distance_m']:7.0f} m, "
              f"TORCS {row['torcs_aalborg_distance_m']:7.0f} m | Alpine-1 JAX "
              f"{row['jaxsim_alpine_distance_m']:7.0f} m, TORCS "
              f"{row['torcs_alpine_distance_m']:7.0f} m", flush=True)
    return rows


def markdown(rows: list[dict]) -> str:
    """The side-by-side table."""
    lines = ["| agent file | whale | Aalborg JAX car (m) | Aalborg TORCS (m) | Alpine-1 JAX car "
             "(m) | Alpine-1 TORCS (m) |", "|---|---|---|---|---|---|"]
    def cell(r: dict, k: str) -> str:
        return f"{r[k + '_distance_m']:,.0f}" + (" (lap)" if r[k + "_lap"] else "")

    for r in rows:
        lines.append(f"| {r['file']} | {r['whale']} | " + " | ".join(
            cell(r, k) for k in ("jaxsim_aalborg", "torcs_aalborg", "jaxsim_alpine",
                                 "torcs_alpine")) + " |")
    return "\n".join(lines) + "\n"


def summary(rows: list[dict]) -> dict:
    """Per track: whales that lap in each backend, and those whose TORCS distance is at
    least 80 % of the JAX car's (issue 13's bar), with the median TORCS / JAX ratio."""
    import numpy as np

    out = {}
    for t in ("aalborg", "alpine"):
        jax_m = np.array([r[f"jaxsim_{t}_distance_m"] for r in rows])
        torcs_m = np.array([r[f"torcs_{t}_distance_m"] for r in rows])
        ratio = torcs_m / np.maximum(jax_m, 1.0)
        out[t] = {"whales": len(rows),
                  "laps_jaxsim": int(sum(r[f"jaxsim_{t}_lap"] for r in rows)),
                  "laps_torcs": int(sum(r[f"torcs_{t}_lap"] for r in rows)),
                  "torcs_at_least_80pct": int(np.sum(torcs_m >= 0.8 * jax_m)),
                  "median_torcs_over_jaxsim": round(float(np.median(ratio)), 3) if rows else None,
                  "median_torcs_m": round(float(np.median(torcs_m)), 1) if rows else None}
    return out


def summary_markdown(summ: dict) -> str:
    """The summary as a small table."""
    lines = ["| track | whales | laps, JAX car | laps, TORCS | TORCS >= 80 % of JAX | median "
             "TORCS / JAX | median TORCS (m) |", "|---|---|---|---|---|---|---|"]
    for t, s in summ.items():
        lines.append(f"| {t} | {s['whales']} | {s['laps_jaxsim']} | {s['laps_torcs']} | "
                     f"{s['torcs_at_least_80pct']} | {s['median_torcs_over_jaxsim']} | "
                     f"{s['median_torcs_m']:,.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Drive the agents, print the table, write the JSON (and the table as .md)."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.agent_transfer",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("agents", nargs="*", help="agent files (default: benchmarks/results/"
                    "agents/*.agent.msgpack)")
    ap.add_argument("--quick", action="store_true", help="the first file, 2,000 steps")
    ap.add_argument("--max-steps", type=int, default=None, help="greedy episode cap "
                    "(default 10,000; --quick 2,000)")
    ap.add_argument("--gear-down-margin", type=float, default=None, metavar="KMH",
                    help="the gearbox's hysteresis in both backends (0: gym_torcs' rule); "
                    "default: what each agent file records of its training (files from "
                    "before 2026-12-22 record nothing: 0)")
    ap.add_argument("--out", default=str(RESULTS / "agent_transfer.json"))
    args = ap.parse_args(argv)
    files, max_steps = agent_files(args.agents, args.quick, args.max_steps)
    t0 = time.perf_counter()
    env_kw = None if args.gear_down_margin is None else car_options(args)
    rows = [r for f in files for r in drive(f, max_steps, env_kw)]
    summ = summary(rows)
    write_results(Path(args.out), {
        "benchmark": "agent_transfer", "quick": args.quick, "agents": rows, "summary": summ,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "wall_s": round(time.perf_counter() - t0, 1)},
        "Saved agents, greedy, on both backends", markdown(rows) + "\n" + summary_markdown(summ))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
