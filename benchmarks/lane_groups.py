"""What lane groups cost: whale training throughput by `DDPGConfig.lane_group`, on the CPU.

    python -m benchmarks.lane_groups [--quick]

One population's DDPG training on the JAX car (Aalborg) through `ddpg_jax.Trainer.run_chunk`,
every whale learning at every step (the warm-up, excluded, runs until all do), with the
CLI's deterministic CPU flag. For each network size the population runs as one vmapped batch
of all whales (lane_group = N, the baseline) and in lane groups of 4 and 1 (the pipeline's
CPU default), interleaved in rounds in this process. Figures: medians over the rounds of
whale env-steps/s (each step one act, one env step and one DDPG update per whale), and each
one's ratio to the one-batch run.
Writes benchmarks/results/lane_groups.json with machine info and the load average.
"""

from __future__ import annotations

import argparse
import datetime
import os
import statistics
import time
from pathlib import Path

from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results" / "lane_groups.json"
# (label, actor widths, critic widths, whales, max batch): the quick and paper presets' nets
WORKLOADS = (("quick nets 64/64", (64, 64), (64, 64), 4, 512),
             ("paper nets 300/600 (Table 3)", (300, 300), (600, 600), 8, 512))


def make_trainer(actor: tuple, critic: tuple, n: int, max_batch: int, group: int,
                 steps: int):
    """A trainer of n whales on Aalborg that learns from step 64 on, `steps` steps a chunk."""
    import ddpg_jax
    from woa_jax.experiment.backends import jaxsim_env

    cfg = ddpg_jax.DDPGConfig(actor_hidden=actor, critic_hidden=critic, buffer_capacity=20_000,
                              max_batch_size=max_batch, warmup_steps=64, n_episodes=None,
                              total_steps=10**7, max_episode_steps=1_000, chunk_steps=steps,
                              lane_group=group)
    benv, params = jaxsim_env("aalborg", 1_000, n, "train")
    return ddpg_jax.make_train(cfg, benv, params)


def whale_hparams(n: int, max_batch: int):
    """The reference set with batch sizes spread over [32, max_batch] (padded minibatch)."""
    import numpy as np

    from ddpg_jax import HParams

    return HParams.reference(n, batch_size=np.linspace(32, max_batch, n).astype(int))


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print its figures and write the JSON."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.lane_groups")
    ap.add_argument("--quick", action="store_true",
                    help="short chunks, 2 rounds; Table 3 nets with batch <= 128 (~2 min)")
    ap.add_argument("--rounds", type=int, default=None, help="timed rounds (default 5)")
    args = ap.parse_args(argv)
    rounds = args.rounds or (2 if args.quick else 5)

    from woa_jax.experiment.runtime import deterministic_cpu

    deterministic_cpu()  # as `python -m woa_jax.run` computes
    import jax

    from woa_jax.experiment.runtime import machine_info

    load0 = os.getloadavg()
    out_rows = []
    for label, actor, critic, n, mb in WORKLOADS:
        steps = (40 if args.quick else 200) if n == 8 else (300 if args.quick else 1_000)
        groups = {"one batch": n, "groups of 4": 4, "groups of 1": 1}
        if args.quick and n == 8:  # Table 3 nets: a smaller padded batch, no groups of 4
            mb, groups = 128, {"one batch": n, "groups of 1": 1}
        trainers, states = {}, {}
        for name, g in groups.items():  # compile, and run until every whale learns
            tr = make_trainer(actor, critic, n, mb, g, steps)
            st = tr.run_chunk(tr.init(jax.random.key(0), whale_hparams(n, mb)))
            while tr.progress(st)["updates"].min() == 0:
                st = tr.run_chunk(st)
            trainers[name], states[name] = tr, jax.block_until_ready(st)
        times: dict[str, list[float]] = {name: [] for name in groups}
        for _ in range(rounds):
            for name, tr in trainers.items():
                t0 = time.perf_counter()
                states[name] = jax.block_until_ready(tr.run_chunk(states[name]))
                times[name].append(time.perf_counter() - t0)
        rate = {k: n * steps / statistics.median(v) for k, v in times.items()}
        row = {"workload": label, "whales": n, "max_batch": mb, "steps_per_round": steps,
               "whale_steps_per_s": rate,
               "ratio_vs_one_batch": {k: v / rate["one batch"] for k, v in rate.items()},
               "round_s": times}
        out_rows.append(row)
        print(f"{label}, {n} whales, whale env-steps/s (each with an update), median of "
              f"{rounds} rounds of {steps} steps:")
        for k, v in rate.items():
            print(f"  {k:12s} {v:9.1f}   x{row['ratio_vs_one_batch'][k]:.2f} vs one batch")
    load1 = os.getloadavg()
    out = {"benchmark": "lane_groups", "quick": args.quick, "rounds": rounds,
           "results": out_rows,
           "machine": {**machine_info(),
                       "date": datetime.datetime.now().isoformat(timespec="seconds"),
                       "load_avg_start": load0, "load_avg_end": load1}}
    print(f"load {load0[0]:.1f} -> {load1[0]:.1f} on {os.cpu_count()} cores")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json_text(out, indent=1) + "\n")
    print(f"wrote {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
