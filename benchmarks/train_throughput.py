"""Training throughput: every whale padded to the search's largest batch, against batch buckets.

    python -m benchmarks.train_throughput [--quick] [--processes K] [--bucket-step 32]

Two workloads, both paths in this one process, interleaved in rounds (every whale learning at
every step; the warm-up is excluded):
  (a) the quick preset's populations: 4 whales, 64/64 nets, batch sizes drawn by WOA from the
      `wide` space, each of the 3 iterations of the committed quick run (seed 0) in turn;
  (b) 8 reference whales (batch 64) with the paper's Table 3 nets.
Paths: "old" is the pipeline before issue 18 (every whale's minibatch padded to the search's
upper bound 512 and masked); "new" is `DDPGConfig.batch_buckets` (`batch_ladder(512, step)`:
the update compiled per bucket, each whale running only its own), the pipeline's default.
Both on one CPU device, the CLI's single-threaded Eigen. The other cores are used by
processes, as `--executor ray` splits a population over workers (bitwise the local run with
lane groups of one): "new, K processes" runs each population split over K worker processes
(balanced by bucket cost), after the interleaved rounds. In-process CPU devices do not help
here: the matmul roofline on N in-process devices at once is about one device's (in the JSON).
Figures: whale env-steps/s (median over rounds), the new/old ratio, useful GFLOP/s (XLA's
FLOP count of each whale's own, unpadded DDPG update at its own batch size, times its steps,
over the time) and the matmul roofline measured here (the best of 256^3 to 1024^3 f32
matmuls on one core; K processes: K times it), for each workload the mean of one measured
just before it and one just after (the machine's speed drifts within a run).
Writes benchmarks/results/train_throughput.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import time
from pathlib import Path

from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results" / "train_throughput.json"
MAX_BATCH = 512  # the wide space's upper bound: what the old path pads every whale to


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.train_throughput",
                                 description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="short rounds, 2 of them")
    ap.add_argument("--rounds", type=int, default=None, help="timed rounds (default 5)")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="host CPU devices for the in-process scaling check (default: one "
                    "per core)")
    ap.add_argument("--bucket-step", type=int, default=32,
                    help="the new path's bucket ladder step (default 32: 32, 64, ..., 512)")
    ap.add_argument("--processes", type=int, default=os.cpu_count() or 1,
                    help="also run the new path split over this many worker processes "
                    "(default: one per core; 1 = skip)")
    ap.add_argument("--out", default=str(RESULTS))
    return ap.parse_args(argv)


QUICK_RUN = Path(__file__).parent / "results" / "quick_run" / "search.json"


def quick_populations() -> list[list[int]]:
    """The batch sizes of each WOA iteration's 4 whales in the committed quick-preset run
    (seed 0, the `wide` space): the populations the quick preset trains."""
    if not QUICK_RUN.exists():
        raise SystemExit(f"{QUICK_RUN} is missing: it holds the quick preset's populations "
                         "(run `python -m woa_jax.run` and copy its search.json there)")
    its = json.loads(QUICK_RUN.read_text())["iterations"]
    return [[int(b) for b in it["values"]["batch_size"]] for it in its]


def workloads(quick: bool) -> list[dict]:
    """(a) the quick preset's populations, (b) 8 Table 3 reference whales."""
    return [
        dict(name="quick_preset_population", actor=(64, 64), critic=(64, 64),
             populations=quick_populations(), buffer=100_000, steps=200 if quick else 1_000),
        dict(name="table3_reference_x8", actor=(300, 300), critic=(600, 600),
             populations=[[64] * 8], buffer=100_000, steps=20 if quick else 100),
    ]


def make_trainer(w: dict, buckets: tuple | None):
    """A trainer of w's whales on Aalborg (lane groups of one, learning from step 64)."""
    import ddpg_jax
    from woa_jax.experiment.backends import jaxsim_env

    cfg = ddpg_jax.DDPGConfig(actor_hidden=w["actor"], critic_hidden=w["critic"],
                              buffer_capacity=w["buffer"], max_batch_size=MAX_BATCH,
                              warmup_steps=64, n_episodes=None, total_steps=10**8,
                              max_episode_steps=1_000, chunk_steps=w["steps"], lane_group=1,
                              batch_buckets=buckets)
    benv, params = jaxsim_env("aalborg", 1_000, len(w["populations"][0]), "train")
    return ddpg_jax.make_train(cfg, benv, params)


def update_flops(w: dict, b: int) -> float:
    """XLA's FLOP count of one whale's DDPG update at exactly batch b (no padding)."""
    import jax
    import jax.numpy as jnp

    import ddpg_jax
    from ddpg_jax.config import REFERENCE_HP as REF
    from ddpg_jax.learner import ddpg_update, learner_init
    from ddpg_jax.replay import Batch
    from sim_track.obs import OBS_DIM

    cfg = ddpg_jax.DDPGConfig(actor_hidden=w["actor"], critic_hidden=w["critic"],
                              max_batch_size=b)
    lrn = learner_init(jax.random.key(0), OBS_DIM, REF["actor_lr"], REF["critic_lr"], cfg)
    z = lambda *s: jnp.zeros((b, *s), jnp.float32)  # noqa: E731
    batch = Batch(z(OBS_DIM), z(cfg.action_dim), z(), z(OBS_DIM), z())
    lowered = jax.jit(ddpg_update, static_argnums=5).lower(lrn, batch, REF["gamma"],
                                                          REF["tau"], b, cfg)
    cost = lowered.compile().cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float(cost["flops"])


def roofline_gflops(devices: int, rounds: int = 5) -> float:
    """The best GFLOP/s of an n^3 f32 matmul (n = 256, 512, 1024) run on each of `devices`
    in-process CPU devices at once."""
    import jax
    import jax.numpy as jnp

    best = 0.0
    for n in (256, 512, 1024):
        reps = max(1, (1024 // n) ** 3)  # about the same work per call
        mm = jax.jit(lambda a, r=reps: jax.lax.fori_loop(0, r, lambda i, y, a=a: a @ y, a))
        xs = [jax.device_put(jnp.full((n, n), 1e-3, jnp.float32), dv)
              for dv in jax.devices("cpu")[:devices]]
        jax.block_until_ready([mm(x) for x in xs])
        ts = []
        for _ in range(rounds):
            t0 = time.perf_counter()
            jax.block_until_ready([mm(x) for x in xs])
            ts.append(time.perf_counter() - t0)
        best = max(best, devices * reps * 2 * n**3 / statistics.median(ts) / 1e9)
    return best


def run_workload(w: dict, paths: dict, rounds: int) -> dict:
    """Both paths of one workload, interleaved, each population in turn; whale-steps/s
    and useful GFLOP/s over all its populations."""
    import jax
    import numpy as np

    from ddpg_jax import HParams

    trainers = {name: make_trainer(w, buckets) for name, buckets in paths.items()}
    flops = {b: update_flops(w, b) for b in sorted({b for p in w["populations"] for b in p})}
    total_s = {name: 0.0 for name in paths}
    whale_steps, useful = 0, 0.0
    times: dict[str, list[list[float]]] = {name: [] for name in paths}
    compile_s: dict[str, float] = {}
    for pop in w["populations"]:
        n = len(pop)
        hp = HParams.reference(n, batch_size=pop)
        states = {}
        for name, tr in trainers.items():
            t0 = time.perf_counter()
            st = tr.run_chunk(tr.init(jax.random.key(0), hp))
            while tr.progress(st)["updates"].min() == 0:
                st = tr.run_chunk(st)
            states[name] = jax.block_until_ready(st)
            compile_s.setdefault(name, round(time.perf_counter() - t0, 1))
        ts: dict[str, list[float]] = {name: [] for name in paths}
        for _ in range(rounds):
            for name, tr in trainers.items():
                t0 = time.perf_counter()
                states[name] = jax.block_until_ready(tr.run_chunk(states[name]))
                ts[name].append(time.perf_counter() - t0)
        for name in paths:
            total_s[name] += statistics.median(ts[name])
            times[name].append([round(t, 4) for t in ts[name]])
        whale_steps += n * w["steps"]
        useful += float(np.sum([flops[b] for b in pop])) * w["steps"]
        print(f"  batches {pop}: " + ", ".join(
            f"{name.split(':')[0]} {n * w['steps'] / statistics.median(ts[name]):.0f}"
            for name in paths) + " whale-steps/s", flush=True)
    return {name: {"whale_steps_per_s": whale_steps / total_s[name],
                   "useful_gflops": useful / total_s[name] / 1e9, "round_s": times[name],
                   "first_chunk_with_compile_s": compile_s[name]} for name in paths}


def snake_split(costs: list[int], k: int) -> list[list[int]]:
    """Whale indices in k equal slices of similar total cost (sorted, dealt in snake order)."""
    order = sorted(range(len(costs)), key=lambda i: -costs[i])
    out: list[list[int]] = [[] for _ in range(k)]
    for r, i in enumerate(order):
        lap, col = divmod(r, k)
        out[col if lap % 2 == 0 else k - 1 - col].append(i)
    return [sorted(o) for o in out]


def process_worker(w: dict, buckets: tuple, pops: list[list[int]], rounds: int, barrier,
                   queue) -> None:
    """One worker process: its slice of each population, rounds started at the barrier."""
    import jax

    from ddpg_jax import HParams

    tr = make_trainer({**w, "populations": pops}, buckets)
    times = []
    for pop in pops:
        n = len(pop)
        hp = HParams.reference(n, batch_size=pop)
        st = tr.run_chunk(tr.init(jax.random.key(0), hp))
        while tr.progress(st)["updates"].min() == 0:
            st = tr.run_chunk(st)
        jax.block_until_ready(st)
        ts = []
        for _ in range(rounds):
            barrier.wait()
            t0 = time.perf_counter()
            st = jax.block_until_ready(tr.run_chunk(st))
            ts.append(time.perf_counter() - t0)
        times.append(ts)
    queue.put(times)


def run_processes(w: dict, buckets: tuple, k: int, rounds: int) -> dict:
    """The new path with each population split over k worker processes (balanced by bucket
    cost, as `--executor ray` splits whales over workers); a round lasts as long as its
    slowest worker."""
    import multiprocessing as mp

    import numpy as np

    from ddpg_jax.config import bucket_of

    ctx = mp.get_context("spawn")
    barrier, queue = ctx.Barrier(k), ctx.Queue()
    slices = []
    for pop in w["populations"]:
        if len(pop) % k:
            raise SystemExit(f"--processes {k}: {len(pop)} whales do not split evenly")
        cost = [buckets[int(i)] for i in np.asarray(bucket_of(buckets, np.array(pop)))]
        slices.append(snake_split(cost, k))
    procs = [ctx.Process(target=process_worker, args=(
        w, buckets, [[pop[i] for i in sl[j]] for pop, sl in zip(w["populations"], slices,
                                                            strict=True)],
        rounds, barrier, queue)) for j in range(k)]
    t0 = time.perf_counter()
    for p in procs:
        p.start()
    per_proc = [queue.get() for _ in procs]
    for p in procs:
        p.join()
    total_s, whale_steps = 0.0, 0
    for i, pop in enumerate(w["populations"]):
        rounds_s = [max(t[i][r] for t in per_proc) for r in range(rounds)]
        total_s += statistics.median(rounds_s)
        whale_steps += len(pop) * w["steps"]
        print(f"  batches {pop} over {k} processes {[[pop[j] for j in s] for s in slices[i]]}:"
              f" {len(pop) * w['steps'] / statistics.median(rounds_s):.0f} whale-steps/s",
              flush=True)
    return {"whale_steps_per_s": whale_steps / total_s, "total_s": total_s,
            "wall_incl_compile_s": round(time.perf_counter() - t0, 1),
            "slices": slices}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print its figures and write the JSON."""
    args = parse_args(argv)
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_force_host_platform_device_count" not in flags:  # before JAX starts
        os.environ["XLA_FLAGS"] = (f"{flags} --xla_force_host_platform_device_count="
                                   f"{args.devices}").strip()
    from woa_jax.experiment.runtime import deterministic_cpu

    deterministic_cpu()  # as `python -m woa_jax.run` computes
    import ddpg_jax
    from woa_jax.experiment.runtime import machine_info

    rounds = args.rounds or (2 if args.quick else 5)
    buckets = ddpg_jax.batch_ladder(MAX_BATCH, args.bucket_step)
    paths = {"old: padded to 512": None, f"new: buckets of {args.bucket_step}": buckets}
    new_name = list(paths)[1]
    proc_name = f"{new_name}, {args.processes} processes"
    load0 = os.getloadavg()
    roof = {d: roofline_gflops(d) for d in sorted({1, args.devices})}
    scaling = roof[args.devices] / roof[1]
    print("matmul roofline (best n^3 f32 matmul, on each device at once): "
          + ", ".join(f"{d} device(s) {g:.1f} GFLOP/s" for d, g in roof.items())
          + f" (x{scaling:.2f} from {args.devices} in-process devices)", flush=True)
    rows, ratios, detail = [], {}, {}
    for w in workloads(args.quick):
        print(f"{w['name']}: populations {w['populations']}, nets {w['actor']}/{w['critic']}",
              flush=True)
        roof_before = roofline_gflops(1)
        res = run_workload(w, paths, rounds)
        if args.processes > 1:
            # by its module name, so the spawned workers unpickle process_worker from it
            # (not from __main__)
            from benchmarks.train_throughput import run_processes as run_procs

            pr = run_procs(w, buckets, args.processes, rounds)
            pr["useful_gflops"] = (res[new_name]["useful_gflops"]
                                   * pr["whale_steps_per_s"] / res[new_name]["whale_steps_per_s"])
            res[proc_name] = pr
        # the machine's speed drifts within a run: the workload's own roofline is the mean
        # of one measured just before it and one just after
        roof_after = roofline_gflops(1)
        roof_w = (roof_before + roof_after) / 2
        print(f"  matmul roofline around it: {roof_before:.1f} before, {roof_after:.1f} after",
              flush=True)
        for name in [*paths, *([proc_name] if args.processes > 1 else [])]:
            # one core's roofline; k processes: k times it (k NumPy matmul processes do run
            # in parallel here; the training's own scaling is what the row measures)
            r = res[name]
            rf = roof_w * (args.processes if name == proc_name else 1)
            rows.append({"workload": w["name"], "path": name,
                         "whale_steps_per_s": round(r["whale_steps_per_s"], 1),
                         "useful_gflops": round(r["useful_gflops"], 2),
                         "roofline_gflops": round(rf, 2),
                         "roofline_gflops_before_after": [round(roof_before, 2),
                                                          round(roof_after, 2)],
                         "fraction_of_roofline": round(r["useful_gflops"] / rf, 3)})
            print(f"  {name:40s} {r['whale_steps_per_s']:9.1f} whale-steps/s  "
                  f"{r['useful_gflops']:7.2f} useful GFLOP/s = "
                  f"{r['useful_gflops'] / rf:.0%} of {rf:.1f}", flush=True)
        old, new = (res[name]["whale_steps_per_s"] for name in paths)
        ratios[w["name"]] = round(new / old, 2)
        if args.processes > 1:
            ratios[f"{w['name']}, {args.processes} processes"] = round(
                res[proc_name]["whale_steps_per_s"] / old, 2)
        detail[w["name"]] = {"populations": w["populations"], "steps_per_round": w["steps"],
                             "actor": w["actor"], "critic": w["critic"], "paths": res}
        print(f"  ratio new/old: x{ratios[w['name']]:.2f}", flush=True)
    out = {"benchmark": "train_throughput", "quick": args.quick, "rounds": rounds,
           "buckets": list(buckets), "rows": rows, "in_process_devices": args.devices,
           "in_process_device_scaling_of_matmul": round(scaling, 3),
           "ratio_new_vs_old": ratios, "roofline_gflops_by_devices": roof, "detail": detail,
           "machine": {**machine_info(),
                       "date": datetime.datetime.now().isoformat(timespec="seconds"),
                       "load_avg_start": load0, "load_avg_end": os.getloadavg()}}
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json_text(out, indent=1) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
