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
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.agent_transfer import agent_files, write_results

RESULTS = Path(__file__).parent / "results"
SPEEDS_KMH = (40, 50, 60, 70, 80, 90, 100, 110, 120, 130)
MAX_STEPS = 1_500  # 30 s: gamma^1500 < 1e-6 for gamma 0.99
ROUND_M = 100.0  # from --at 130 m, metres driven beyond which the car got round the corner


@functools.cache
def _drive(cfg: Any) -> Any:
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
        _drive(ag.config)(ag.actor, ag.critic, ag.hp.gamma,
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


def summary(rows: list[dict]) -> dict:
    """Over the whales that get round the corner from some speeds and not from others
    (metres > ``ROUND_M``): how many have their best return, and their critic's best Q, at
    a speed that does not get round; and the median rank correlation over all whales."""
    mixed = [r for r in rows if min(r["metres"]) <= ROUND_M < max(r["metres"])]

    def off(r: dict, key: str) -> bool:
        return r["metres"][r["speeds_kmh"].index(r[key])] <= ROUND_M

    return {"round_m": ROUND_M, "whales": len(rows), "mixed_whales": len(mixed),
            "return_best_off_road": sum(off(r, "return_best_kmh") for r in mixed),
            "q_best_off_road": sum(off(r, "q_best_kmh") for r in mixed),
            "median_spearman": round(float(np.median([r["spearman_q_return"] for r in rows])),
                                     3) if rows else None}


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
    s = summary(rows)
    lines += ["", f"Of {s['whales']} whales, {s['mixed_whales']} get round the corner (more "
              f"than {s['round_m']:.0f} m) from some speeds only; of those, the best return "
              f"is at a speed that does not for {s['return_best_off_road']}, the critic's "
              f"best Q for {s['q_best_off_road']}. Median rank correlation "
              f"{s['median_spearman']:+.2f}."]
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
    write_results(Path(args.out), {
        "benchmark": "arrival_speed", "quick": args.quick, "at_m": args.at,
        "summary": summary(rows), "agents": rows, "date": t0.isoformat(timespec="seconds"),
        "wall_s": round((datetime.datetime.now() - t0).total_seconds(), 1)},
        f"The critic and the arrival speed: {args.at:.0f} m past Aalborg's line",
        markdown(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
