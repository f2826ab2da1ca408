"""How far a trained critic's Q lies from the return its own greedy policy collects.

    python -m benchmarks.critic_bias [--quick] [--max-steps N] [AGENT.agent.msgpack ...]

The check of TD3's Fig. 1 (Fujimoto et al. 2018) on our task: for every whale of every
agent file (``ddpg_jax.checkpoint.save_agent``; default: ``benchmarks/results/agents/``),
one greedy episode from the start line of Aalborg on the JAX car (the paper's rules), and at
every step t the critic's Q(s_t, mu(s_t)) against the discounted return actually collected
from t, G_t = sum_k gamma^k r_(t+k) with the whale's own gamma. Twin critics: the first
(the one the actor follows) and the smaller of the two. Steps whose return the step cap cuts
off (the last 5/(1 - gamma) steps of a truncated episode) are left out. Per whale: the
relative bias mean(Q - G) / mean|G| over the episode and over its last 100 steps when it
ended early (the approach to the crash), with the distance driven. ``--quick``: the first
file, 2,000 steps. Writes ``benchmarks/results/critic_bias.{json,md}``.
"""

from __future__ import annotations

import argparse
import datetime
import functools
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.agent_transfer import agent_files
from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results"
CRASH_STEPS = 100


@functools.cache
def _trace(cfg: Any, max_steps: int) -> Any:
    """A jitted greedy Aalborg rollout of N actors recording observation, action, reward and
    liveness (the critic is applied afterwards). A separate XLA program from
    ``learning.greedy``'s: the last bits differ, and after some hundred metres the path can
    (a greedy run is chaotic; 200k seed 1 of ``steercar``: 2,773 m there, 3,326 m here)."""
    import jax
    import jax.numpy as jnp

    from ddpg_jax.networks import actor_apply
    from sim_track.env import SimTrackEnv

    env = SimTrackEnv()
    params = env.default_params(track="aalborg", max_steps=max_steps)

    @jax.jit
    def run(actors: Any) -> dict:
        n = jax.tree_util.tree_leaves(actors)[0].shape[0]
        obs, st = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.key(0),
                                                                          n), params)

        def body(c: tuple, _: Any) -> tuple:
            obs, st, live = c
            a = jax.vmap(actor_apply, in_axes=(0, 0, None))(actors, obs, cfg)
            obs2, st2, r, term, trunc, info = jax.vmap(env.step, in_axes=(None, 0, 0, None))(
                jax.random.key(1), st, a, params)
            rec = dict(obs=obs, a=a, r=r, live=live, term=live & term,
                       dist=jnp.where(live, info["distance"], 0.0))
            return (obs2, st2, live & ~(term | trunc)), rec

        return jax.lax.scan(body, (obs, st, jnp.ones(n, bool)), None, length=max_steps)[1]

    return run


@functools.cache
def _q(cfg: Any) -> Any:
    """Q of every critic of N agents on their recorded steps: [T, N, C]."""
    import jax

    from ddpg_jax.losses import critic_values

    one = lambda c, o, a: critic_values(c, o, a, cfg).T  # noqa: E731  [T, C]
    return jax.jit(lambda critics, obs, a: jax.vmap(one, in_axes=(0, 1, 1), out_axes=1)(
        critics, obs, a))


def returns(r: np.ndarray, gamma: float) -> np.ndarray:
    """G_t = r_t + gamma G_(t+1) over one episode's rewards (0 after its end)."""
    g, out = 0.0, np.zeros_like(r, dtype=np.float64)
    for t in range(len(r) - 1, -1, -1):
        g = r[t] + gamma * g
        out[t] = g
    return out


def bias_rows(path: Path, max_steps: int) -> list[dict]:
    """Per whale of one agent file: distance, relative bias over the episode and the crash."""
    import jax

    from ddpg_jax.checkpoint import load_agent

    ag = load_agent(path)
    tr = _trace(ag.config, max_steps)(ag.actor)
    q = np.asarray(_q(ag.config)(ag.critic, tr["obs"], tr["a"]))  # [T, N, C]
    rec = {k: np.asarray(v).T for k, v in jax.device_get(tr).items() if k not in ("obs", "a")}
    rec["q1"], rec["qmin"] = q[:, :, 0].T, q.min(axis=2).T  # [N, T]
    scale = float(ag.config.reward_scale)
    rows = []
    for i, gamma in enumerate(np.asarray(ag.hp.gamma, np.float64)):
        steps = int(rec["live"][i].sum())
        crashed = bool(rec["term"][i].any())
        g = returns(rec["r"][i][:steps].astype(np.float64), gamma)
        keep = steps if crashed else max(0, steps - int(5 / (1 - gamma)))
        row = {"file": path.name, "whale": i, "gamma": round(float(gamma), 4),
               "steps": steps, "crashed": crashed,
               "distance_m": round(float(rec["dist"][i].sum()), 1), "twin": ag.config.twin_critics}
        for name in ("q1", "qmin"):
            q = rec[name][i][:steps].astype(np.float64) / scale
            row[f"bias_{name}"] = _rel(q[:keep], g[:keep])
            row[f"crash_bias_{name}"] = _rel(q[-CRASH_STEPS:], g[-CRASH_STEPS:]) if crashed \
                else None
        rows.append(row)
        print(f"{path.name} #{i}: {row['distance_m']:7.0f} m in {steps} steps, Q1 bias "
              f"{_pct(row['bias_q1'])} over the episode, {_pct(row['crash_bias_q1'])} over "
              f"its last {CRASH_STEPS} steps before a crash", flush=True)
    return rows


def _rel(q: np.ndarray, g: np.ndarray) -> float | None:
    """mean(Q - G) / mean|G| (None for no steps)."""
    if len(q) == 0:
        return None
    return round(float(np.mean(q - g) / max(np.mean(np.abs(g)), 1e-9)), 4)


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v:+.1%}"


def markdown(rows: list[dict]) -> str:
    """One line per whale."""
    lines = ["| agent file | whale | Aalborg (m) | Q bias, episode | Q bias, last "
             f"{CRASH_STEPS} steps before the crash | min-of-twins bias, episode |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['file']} | {r['whale']} | {r['distance_m']:,.0f}"
                     f"{'' if r['crashed'] else ' (no crash)'} | {_pct(r['bias_q1'])} | "
                     f"{_pct(r['crash_bias_q1'])} | "
                     f"{_pct(r['bias_qmin']) if r['twin'] else '-'} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.critic_bias", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("files", nargs="*", type=Path, help="agent files (default: all of "
                    "benchmarks/results/agents/*.agent.msgpack)")
    ap.add_argument("--quick", action="store_true", help="the first file, 2,000 steps")
    ap.add_argument("--max-steps", type=int, default=None, help="step cap (default 10,000)")
    ap.add_argument("--out", type=Path, default=RESULTS / "critic_bias.json")
    args = ap.parse_args(argv)
    files, max_steps = agent_files(args.files, args.quick, args.max_steps)
    rows = [r for f in files for r in bias_rows(f, max_steps)]
    out = {"date": datetime.date.today().isoformat(), "max_steps": max_steps,
           "crash_steps": CRASH_STEPS, "agents": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json_text(out, indent=1))
    args.out.with_suffix(".md").write_text(markdown(rows))
    print(markdown(rows))


if __name__ == "__main__":
    main()
