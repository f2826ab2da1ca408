"""Saved agents driven greedily from K nearby starts on the JAX car: a robust greedy figure.

    python -m benchmarks.greedy_starts [--quick] [--starts K] [AGENT.agent.msgpack ...]

A greedy episode from the start line is one chaotic trajectory: the same actor run in
another XLA program (the last bits of its floats differ) has been seen to lap in one and
stop at 390 m in the other. This drives every whale of every agent file
(``ddpg_jax.checkpoint.save_agent``; default: all of ``benchmarks/results/agents/``) from K
starts at rest, 0, 2, 4, ... m past the line of Aalborg and of Alpine-1 (the paper's
episode rules, up to 10,000 steps) and counts how many lap Aalborg and how many drive
>= 3,000 m of Alpine-1 (the learning issue's bar, per start). ``--quick``: the first file,
4 starts, 2,000 steps. Writes ``benchmarks/results/greedy_starts.{json,md}``.
"""

from __future__ import annotations

import argparse
import datetime
import time
from pathlib import Path

from benchmarks.agent_transfer import agent_files, write_results
from benchmarks.learning import greedy_from_starts

RESULTS = Path(__file__).parent / "results"


def drive(path: Path, k: int, max_steps: int) -> list[dict]:
    """Every whale of one agent file from K starts on both tracks."""
    from ddpg_jax.checkpoint import load_agent

    ag = load_agent(path)
    rows = []
    for i, r in enumerate(greedy_from_starts(ag.actor, ag.config, {}, k, max_steps)):
        rows.append({"file": path.name, "whale": i, "max_steps": max_steps, **r})
        print(f"{path.name} #{i}: Aalborg laps {r['aalborg_laps_of_starts']}/{k} "
              f"({', '.join(map(str, r['aalborg_m_of_starts']))} m) | Alpine-1 >= 3,000 m "
              f"{r['alpine_3000m_of_starts']}/{k}", flush=True)
    return rows


def markdown(rows: list[dict]) -> str:
    """One line per whale: counts of K and the metres from each start."""
    lines = ["| agent file | whale | Aalborg laps of K | Alpine-1 >= 3,000 m of K | Aalborg m "
             "per start | Alpine-1 m per start |", "|---|---|---|---|---|---|"]
    for r in rows:
        k = r["starts"]
        lines.append(f"| {r['file']} | {r['whale']} | {r['aalborg_laps_of_starts']} / {k} | "
                     f"{r['alpine_3000m_of_starts']} / {k} | "
                     + ", ".join(f"{v:,}" for v in r["aalborg_m_of_starts"]) + " | "
                     + ", ".join(f"{v:,}" for v in r["alpine_m_of_starts"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Drive the agents, print the table, write the JSON and the .md."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.greedy_starts", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("agents", nargs="*", help="agent files (default: benchmarks/results/"
                    "agents/*.agent.msgpack)")
    ap.add_argument("--quick", action="store_true", help="the first file, 4 starts, 2,000 "
                    "steps")
    ap.add_argument("--starts", type=int, default=None, metavar="K",
                    help="starts per track (default 8; --quick 4)")
    ap.add_argument("--max-steps", type=int, default=None, help="greedy episode cap "
                    "(default 10,000; --quick 2,000)")
    ap.add_argument("--out", default=str(RESULTS / "greedy_starts.json"))
    args = ap.parse_args(argv)
    k = args.starts if args.starts is not None else (4 if args.quick else 8)
    if k < 1:
        raise SystemExit(f"--starts: a number of starts >= 1, got {k}")
    files, max_steps = agent_files(args.agents, args.quick, args.max_steps)
    t0 = time.perf_counter()
    rows = [r for f in files for r in drive(f, k, max_steps)]
    write_results(Path(args.out), {
        "benchmark": "greedy_starts", "quick": args.quick, "starts": k, "agents": rows,
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
        "wall_s": round(time.perf_counter() - t0, 1)},
        f"Saved agents, greedy from {k} starts 0, 2, ... m past the line (JAX car)",
        markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
