"""Does the critic know how fast to arrive at Aalborg's first corner?

    python -m benchmarks.arrival_speed [--quick] [--at M] [AGENT.agent.msgpack ...]

For every whale of every agent file (``ddpg_jax.checkpoint.save_agent``; default:
``benchmarks/results/agents/``): the car is put on Aalborg's centreline ``--at`` metres past
the line (default 130 m, about 60 m before the first corner) rolling at 40-130 km/h (the
env's flying starts, ``sim_track.env``), the whale's greedy policy drives on (the paper's
rules, up to 1,500 steps), and its critic's Q(s, mu(s)) at that start (the first critic
where there are twins) is set against the discounted return the policy then collects, with
the whale's own gamma, and the metres it drives. A critic that knows the corner ranks the
arrival speeds as the returns do; the learning issue's agents that never brake rank a
speed that crashes above one that gets through. Per whale: Q, return and metres per speed,
the speed each prefers, and Spearman's rank correlation of Q with the return. ``--quick``:
the first file, 3 speeds. Writes ``benchmarks/results/arrival_speed.{json,md}``.
"""

from __future__ import annotations

import argparse
import datetime
import functools
import json
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.agent_transfer import agent_files

RESULTS = Path(__file__).parent / "results"
SPEEDS_KMH = (40, 50, 60, 70, 80, 90, 100, 110, 120, 130)
MAX_STEPS = 1_500  # 30 s: gamma^1500 < 1e-6 for gamma 0.99


@functools.cache
def _drive(cfg: Any, n_speeds: int) -> Any:
    """Jitted: N actors x S flying starts (params' table), greedy; (Q, return, metres)."""
    import jax
    import jax.numpy as jnp

    from ddpg_jax.losses import critic_values
    from ddpg_jax.networks import actor_apply
    from sim_track.env import SimTrackEnv

    env = SimTrackEnv()

    def one(actor: Any, critic: Any, gamma: Any, k: Any, params: Any) -> tuple:
        obs, st = env.reset_at(k, params)
        q = critic_values(critic, obs[None], actor_apply(actor, obs, cfg)[None], cfg)[0, 0]

        def body(c: tuple, _: Any) -> tuple:
            obs, st, live, ret, disc, dist = c
            obs, st, r, term, trunc, info = env.step(jax.random.key(1), st,
                                                     actor_apply(actor, obs, cfg), params)
            ret, dist = ret + live * disc * r, dist + live * info["distance"]
            return (obs, st, live * (1.0 - (term | trunc)), ret, disc * gamma, dist), None

        z = jnp.float32(0.0)
        c = jax.lax.scan(body, (obs, st, jnp.float32(1.0), z, jnp.float32(1.0), z), None,
                         length=MAX_STEPS)[0]
        return q / cfg.reward_scale, c[3], c[5]

    over_speeds = jax.vmap(one, in_axes=(None, None, None, 0, None))
    return jax.jit(jax.vmap(over_speeds, in_axes=(0, 0, 0, None, None)))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Rank correlation (no ties expected in float returns)."""
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def speed_rows(path: Path, at_m: float, speeds: tuple[int, ...]) -> list[dict]:
    """Per whale of one agent file: Q, return and metres per arrival speed."""
    import jax
    import jax.numpy as jnp

    from ddpg_jax.checkpoint import load_agent
    from sim_track.env import SimTrackEnv, with_starts

    ag = load_agent(path)
    env = SimTrackEnv()
    params = env.default_params("aalborg", max_steps=MAX_STEPS)
    kmh = np.asarray(speeds, np.float32)
    params = with_starts(params, jnp.full(len(kmh), at_m, jnp.float32), jnp.asarray(kmh / 3.6))
    q, ret, dist = (np.asarray(v, np.float64) for v in jax.device_get(
        _drive(ag.config, len(kmh))(ag.actor, ag.critic, ag.hp.gamma,
                                    jnp.arange(len(kmh)), params)))
    rows = []
    for i in range(q.shape[0]):
        row = {"file": path.name, "whale": i, "at_m": at_m, "speeds_kmh": list(speeds),
               "q": [round(v) for v in q[i]], "return": [round(v) for v in ret[i]],
               "metres": [round(v) for v in dist[i]],
               "q_best_kmh": int(kmh[np.argmax(q[i])]),
               "return_best_kmh": int(kmh[np.argmax(ret[i])]),
               "spearman_q_return": round(spearman(q[i], ret[i]), 3)}
        rows.append(row)
        print(f"{path.name} #{i}: critic prefers {row['q_best_kmh']} km/h, the returns "
              f"{row['return_best_kmh']} km/h (rank corr. {row['spearman_q_return']:+.2f}); "
              "metres " + ", ".join(f"{s}:{m}" for s, m in zip(speeds, row["metres"],
                                                                 strict=True)), flush=True)
    return rows


def markdown(rows: list[dict]) -> str:
    """One line per whale: preferred speeds, rank correlation, metres per speed."""
    if not rows:
        return ""
    sp = rows[0]["speeds_kmh"]
    lines = ["| agent file | whale | critic's best km/h | returns' best km/h | rank corr. Q vs "
             "return | metres driven from " + ", ".join(map(str, sp)) + " km/h |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['file']} | {r['whale']} | {r['q_best_kmh']} | "
                     f"{r['return_best_kmh']} | {r['spearman_q_return']:+.2f} | "
                     + ", ".join(f"{m:,}" for m in r["metres"]) + " |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Drive the agents from the flying starts, print the table, write JSON and .md."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.arrival_speed", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("agents", nargs="*", help="agent files (default: benchmarks/results/"
                    "agents/*.agent.msgpack)")
    ap.add_argument("--quick", action="store_true", help="the first file, 3 speeds")
    ap.add_argument("--at", type=float, default=130.0, metavar="M",
                    help="metres past Aalborg's line where the car starts (default 130)")
    ap.add_argument("--out", default=str(RESULTS / "arrival_speed.json"))
    args = ap.parse_args(argv)
    if not 0.0 <= args.at < 2_000.0:
        raise SystemExit(f"--at: metres past the line in [0, 2000), got {args.at}")
    files, _ = agent_files(args.agents, args.quick, None)
    speeds = (40, 80, 120) if args.quick else SPEEDS_KMH
    t0 = datetime.datetime.now()
    rows = [r for f in files for r in speed_rows(f, args.at, speeds)]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({
        "benchmark": "arrival_speed", "quick": args.quick, "at_m": args.at, "agents": rows,
        "date": t0.isoformat(timespec="seconds"),
        "wall_s": round((datetime.datetime.now() - t0).total_seconds(), 1)}, indent=1) + "\n")
    table = markdown(rows)
    out.with_suffix(".md").write_text(
        f"# The critic and the arrival speed: {args.at:.0f} m past Aalborg's line\n\n" + table)
    print(table)
    print(f"wrote {out} and {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
