"""Issue 13: the dynamic agents of agent_transfer_dynamic*.json driven greedily on today's
JAX car at the JAX car's step (0.02 s) and at TORCS's mean robot period (0.0207 s), against
the TORCS distances those files recorded (TORCS's side does not depend on the JAX car).

    python docs/notes/scripts/issue13_dt_and_transfer.py
"""
from __future__ import annotations

import json
import math
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from benchmarks.learning import greedy  # noqa: E402
from ddpg_jax.checkpoint import load_agent  # noqa: E402

RESULTS = ROOT / "benchmarks" / "results"
FILES = ("agent_transfer_dynamic.json", "agent_transfer_dynamic_s12.json")
TRACKS = {"aalborg": "aalborg", "alpine-1": "alpine"}


def main() -> None:
    rows = [r for f in FILES for r in json.loads((RESULTS / f).read_text())["agents"]]
    by_file: dict[str, list[dict]] = {}
    for r in rows:
        by_file.setdefault(r["file"], []).append(r)
    for dt in (0.02, 0.0207):
        out = {t: {"laps": 0, "ok80": 0, "ratios": [], "logerr": []} for t in TRACKS}
        held = 0
        for name, rs in by_file.items():
            ag = load_agent(RESULTS / "agents" / "dynamic" / name)
            env_kw = dict(rs[0]["env"], dt=dt)
            for track, key in TRACKS.items():
                res = greedy(ag.actor, ag.config, track, env_kw, rs[0]["max_steps"])
                for r in rs:
                    jm = float(res["distance_m"][r["whale"]])
                    tm = r[f"torcs_{key}_distance_m"]
                    o = out[track]
                    lap = bool(res["lap"][r["whale"]])
                    o["laps"] += lap
                    held += lap and track == "aalborg" and r[f"torcs_{key}_lap"]
                    o["ok80"] += tm >= 0.8 * jm
                    o["ratios"].append(tm / max(jm, 1.0))
                    o["logerr"].append(abs(math.log(max(jm, 1.0) / max(tm, 1.0))))
        for track, o in out.items():
            print(f"dt {dt}: {track}: {len(o['ratios'])} agents, JAX laps {o['laps']}, TORCS >= "
                  f"80 % of JAX {o['ok80']}, median TORCS/JAX {statistics.median(o['ratios']):.3f},"
                  f" mean |log(JAX/TORCS)| {statistics.mean(o['logerr']):.3f}")
        print(f"dt {dt}: Aalborg JAX laps that TORCS laps too: {held}")


if __name__ == "__main__":
    main()
