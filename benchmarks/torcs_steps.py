"""Steps per second on real TORCS: plain Python client vs the JAX env (three step paths).

    python -m benchmarks.torcs_steps [--quick]

For 1, 2 and 4 instances, with a trivial policy (steer to the axis, throttle to ~50 km/h):
- ``client``: a plain Python loop over ScrClient (send every car's action, then read every
  car's message), the fast decode path, no episode logic;
- ``pool``: the host side of the envs (TorcsPool.step: episode rules, auto-reset, faults);
- ``io_callback``: TorcsBatchEnv.step in a jitted lax.scan (one ordered io_callback per step
  for all cars), compile excluded;
- ``direct``: the same env with a Python host call per step (torcs_bridge.host_call
  "direct": the io_callback effect and lowering without io_callback's per-call device_put);
- ``native``: the same env with its default step (torcs_bridge.native: the exchange, decoding
  and episode rules in C++ as an XLA FFI call, Python only at episode ends and faults).
Figures are car-steps per second (instances x steps / s), medians over repeats; the
io_callback figure is also given as a ratio to the client figure measured in the same run.
Targets: >= 10,000 steps/s for one instance through the client, >= 80 % of it through
the env. Writes benchmarks/results/torcs_steps.json.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from torcs_bridge import host_call, native, paths, protocol, scripted
from torcs_bridge.batch_env import TorcsBatchEnv
from torcs_bridge.client import ScrClient
from torcs_bridge.launcher import RaceConfig, TorcsProcess
from torcs_bridge.pool import EpisodeRules, TorcsPool
from woa_jax.experiment.runstore import json_text

RESULT = Path(__file__).resolve().parent / "results" / "torcs_steps.json"


def bench_client(n: int, steps: int) -> tuple[float, float]:
    """(car-steps/s, Python CPU us per car-step) of a plain client loop over n instances."""
    procs = [TorcsProcess(RaceConfig(track="aalborg")) for _ in range(n)]
    try:
        clis = [ScrClient(p.port, alive=p.alive) for p in procs]
        for c in clis:
            c.identify()
        cores = [c.recv_core() for c in clis]
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            for c, v in zip(clis, cores, strict=True):
                st, ac, br = scripted.follow_axis(v[0], v[20], v[21])
                c.send(protocol.encode_action(st, ac, br, scripted.gear_for(v[21])))
            cores = [c.recv_core() for c in clis]
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        for c in clis:
            c.end_episode()
            c.close()
        return n * steps / dt, cpu / (n * steps) * 1e6
    finally:
        for p in procs:
            p.close(grace_s=2.0)


def _np_policy(obs: np.ndarray) -> np.ndarray:
    steer = np.clip(obs[:, 0] * 10.0 - obs[:, 20] * 0.1, -1.0, 1.0)
    accel = np.where(obs[:, 21] * 300.0 < 50.0, 0.4, 0.0)
    return np.stack([steer, accel, np.zeros_like(steer)], axis=1)


def bench_pool(n: int, steps: int) -> tuple[float, float]:
    """(car-steps/s, CPU us per car-step) of TorcsPool.step (host side of the envs, no JAX)."""
    pool = TorcsPool(n)
    try:
        from torcs_bridge.pool import raw_obs

        obs = raw_obs(pool.reset("aalborg", EpisodeRules(max_steps=1_000_000)))
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(steps):
            obs = pool.step(_np_policy(obs))["obs"]
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        return n * steps / dt, cpu / (n * steps) * 1e6
    finally:
        pool.close()


def _jnp_policy(obs: jax.Array) -> jax.Array:
    steer = jnp.clip(obs[:, 0] * 10.0 - obs[:, 20] * 0.1, -1.0, 1.0)
    accel = jnp.where(obs[:, 21] * 300.0 < 50.0, 0.4, 0.0)
    return jnp.stack([steer, accel, jnp.zeros_like(steer)], axis=1)


def bench_env(n: int, steps: int, repeats: int, mode: str) -> list[tuple[float, float]]:
    """(car-steps/s, CPU us per car-step) of TorcsBatchEnv.step in a jitted scan."""
    benv = TorcsBatchEnv(n, host_call_mode=mode)
    params = benv.default_params(track="aalborg", max_steps=1_000_000)
    keys = jax.random.split(jax.random.key(0), n)

    @jax.jit
    def chunk(obs, st):
        def body(c, _):
            o, s = c
            o2, s2, r, te, tr, _ = benv.step(keys, s, _jnp_policy(o), params)
            return (o2, s2), r

        (obs, st), r = jax.lax.scan(body, (obs, st), None, length=steps)
        return obs, st, r.sum()

    try:
        obs, st = jax.jit(benv.reset)(keys, params)
        obs, st, _ = jax.block_until_ready(chunk(obs, st))  # compile + warm
        out = []
        for _ in range(repeats):
            t0, c0 = time.perf_counter(), time.process_time()
            obs, st, _ = jax.block_until_ready(chunk(obs, st))
            dt, cpu = time.perf_counter() - t0, time.process_time() - c0
            out.append((n * steps / dt, cpu / (n * steps) * 1e6))
        return out
    finally:
        benv.close()


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the figures, write the JSON."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.torcs_steps")
    ap.add_argument("--quick", action="store_true", help="fewer steps and repeats (~1 min)")
    ap.add_argument("--instances", default="1,2,4")
    args = ap.parse_args(argv)
    if not paths.installed():
        print("TORCS or the robot is not installed: python -m torcs_bridge.install",
              file=sys.stderr)
        return 1
    steps, repeats = (1500, 3) if args.quick else (5000, 5)
    load0 = os.getloadavg()
    rows = []
    for n in [int(x) for x in args.instances.split(",")]:
        client = [bench_client(n, steps) for _ in range(repeats)]
        pool = [bench_pool(n, steps) for _ in range(repeats)]
        io = bench_env(n, steps, repeats, "io_callback")
        runs_all = [("client", client), ("pool", pool), ("io_callback", io)]
        if host_call.DIRECT_AVAILABLE:
            runs_all.append(("direct", bench_env(n, steps, repeats, "direct")))
        if native.available():
            runs_all.append(("native", bench_env(n, steps, repeats, "native")))
        row = {"instances": n}
        for name, runs in runs_all:
            row[f"{name}_steps_per_s"] = statistics.median(r[0] for r in runs)
            row[f"{name}_cpu_us_per_step"] = statistics.median(r[1] for r in runs)
            row[f"{name}_all_steps_per_s"] = [r[0] for r in runs]
        for name, _ in runs_all[2:]:
            row[f"{name}_over_client"] = row[f"{name}_steps_per_s"] / row["client_steps_per_s"]
        rows.append(row)
        print(f"{n} instance(s): client {row['client_steps_per_s']:8.0f} steps/s | pool "
              f"{row['pool_steps_per_s']:8.0f} | io_callback {row['io_callback_steps_per_s']:8.0f}"
              f" ({row['io_callback_over_client']:.0%} of client); Python CPU us/step: client "
              f"{row['client_cpu_us_per_step']:.0f}, pool {row['pool_cpu_us_per_step']:.0f}, "
              f"io_callback {row['io_callback_cpu_us_per_step']:.0f}", flush=True)
        for name, what in (("direct", "a Python host call per step"),
                           ("native", "the native step (default)")):
            if f"{name}_steps_per_s" in row:
                print(f"    env with {what}: {row[f'{name}_steps_per_s']:8.0f} steps/s "
                      f"({row[f'{name}_over_client']:.0%} of client), Python CPU us/step "
                      f"{row[f'{name}_cpu_us_per_step']:.0f}", flush=True)
    load1 = os.getloadavg()
    one = next((r for r in rows if r["instances"] == 1), None)
    result = {
        "benchmark": "torcs_steps",
        "quick": args.quick,
        "steps_per_repeat": steps,
        "repeats": repeats,
        "rows": rows,
        "targets": {
            "client_1_instance_steps_per_s": 10_000,
            "io_callback_over_client": 0.8,
            "met_client": None if one is None else one["client_steps_per_s"] >= 10_000,
            "met_io_callback": None if one is None else one["io_callback_over_client"] >= 0.8,
            "met_direct": None if one is None or "direct_over_client" not in one
            else one["direct_over_client"] >= 0.8,
            "met_native": None if one is None or "native_over_client" not in one
            else one["native_over_client"] >= 0.8,
        },
        "machine": {
            "cpu_count": os.cpu_count(),
            "platform": platform.platform(),
            "python": platform.python_version(),
            "jax": jax.__version__,
            "loadavg_before": load0,
            "loadavg_after": load1,
            "under_load": max(load0[0], load1[0]) > 0.5 * (os.cpu_count() or 1),
        },
        "date": datetime.datetime.now().isoformat(timespec="seconds"),
    }
    RESULT.parent.mkdir(parents=True, exist_ok=True)
    RESULT.write_text(json_text(result, indent=2))
    print(f"load average before {load0[0]:.1f}, after {load1[0]:.1f} on {os.cpu_count()} CPUs;"
          f" wrote {RESULT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
