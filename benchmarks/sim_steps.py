"""Car-steps per second of sim_track with a scripted policy, inside one jitted lax.scan.

    python -m benchmarks.sim_steps [--quick] [--track alpine-1] [--host-devices 2]

Batch sizes 1, 8, 64, 1024, 4096 (vmap over cars); the rollout splits one key per car per
step, as a training loop does. Also where a step's time goes at batch 1024, by ablation:
the same rollout traced with the rangefinders (or the localisation) replaced by a constant
stand-in. Medians of repeats, wall time and process CPU time (CPU time is steadier on a
shared machine); writes benchmarks/results/sim_steps.json.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import sim_track.env as env_mod
from sim_track.env import SimTrackEnv
from sim_track.scripted import scripted_action
from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results" / "sim_steps.json"


def _rollout_fn(env: SimTrackEnv, params, batch: int, steps: int, devices: int = 1,
                split: bool = True):
    """Jitted rollout of ``batch`` cars for ``steps`` steps (split over host devices)."""
    if devices > 1:
        if batch % devices:
            raise ValueError(f"batch {batch} is not a multiple of --host-devices {devices}")
        mesh = jax.sharding.Mesh(np.array(jax.devices()[:devices]), ("cars",))
        local = _rollout_body(env, params, batch // devices, steps, split)
        spec = jax.sharding.PartitionSpec("cars")
        sharded = jax.shard_map(lambda k: local(k[0])[None], mesh=mesh, in_specs=spec,
                                out_specs=spec, check_vma=False)
        return jax.jit(lambda key: sharded(jax.random.split(key, devices)).sum())
    return jax.jit(_rollout_body(env, params, batch, steps, split))


def _rollout_body(env: SimTrackEnv, params, batch: int, steps: int, split: bool = True):
    def run(key):
        keys = jax.random.split(key, batch)
        obs, st = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def body(carry, k):
            obs, st = carry
            ks = jax.random.split(k, batch) if split else keys  # ablation: reuse keys
            obs, st, r, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                ks, st, scripted_action(obs), params)
            return (obs, st), r.sum()

        (obs, st), rs = jax.lax.scan(body, (obs, st), jax.random.split(key, steps))
        return rs.sum() + obs.sum()

    return run


def _time(fn, arg, repeats: int) -> tuple[float, float]:
    """Median wall and process-CPU seconds of ``fn(arg)`` after a compile/warm-up call."""
    jax.block_until_ready(fn(arg))
    wall, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(arg))
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


@contextlib.contextmanager
def _without(name: str):
    """Trace the env with one stage replaced by a constant-cost stand-in (ablation)."""
    orig = getattr(env_mod, name)
    if name == "rangefinders":
        def stub(track, seg, x, y, yaw, angles, max_range=200.0):
            return jnp.full(angles.shape, 100.0) + 0.0 * x
    else:
        def stub(track, seg, x, y):
            z = 0.0 * x
            return seg, z, z + 0.1, z, z
    setattr(env_mod, name, stub)
    try:
        yield
    finally:
        setattr(env_mod, name, orig)


def _profile(env: SimTrackEnv, params, batch: int, steps: int, repeats: int) -> dict:
    """Where a batched step's time goes: the full rollout minus ablated stages (CPU us)."""
    out = {}
    fns = {"full": _rollout_fn(env, params, batch, steps),
           "no_key_split": _rollout_fn(env, params, batch, steps, split=False)}
    for stage in ("rangefinders", "localise"):
        with _without(stage):
            fn = _rollout_fn(env, params, batch, steps)
            jax.block_until_ready(fn(jax.random.key(0)))  # trace + compile with the stub
        fns["no_" + stage] = fn
    for name, fn in fns.items():
        wall, cpu = _time(fn, jax.random.key(0), repeats)
        out[name] = {"wall_us_per_car_step": 1e6 * wall / (batch * steps),
                     "cpu_us_per_car_step": 1e6 * cpu / (batch * steps)}
    full = out["full"]["cpu_us_per_car_step"]
    out["share_of_cpu"] = {
        "rangefinders": 1.0 - out["no_rangefinders"]["cpu_us_per_car_step"] / full,
        "localise": 1.0 - out["no_localise"]["cpu_us_per_car_step"] / full,
        "key split (the caller's)": 1.0 - out["no_key_split"]["cpu_us_per_car_step"] / full,
    }
    out["share_of_cpu"]["rest (physics, obs, reward, resets, policy)"] = (
        1.0 - sum(out["share_of_cpu"].values()))
    return out


def _steps(batch: int, quick: bool) -> int:
    """Rollout length for a batch size (about 400k car-steps a run; --quick an eighth of that)."""
    return max(100, 100_000 // batch // 2) if quick else max(200, min(4000, 400_000 // batch))


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and write its JSON."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--track", default="aalborg")
    ap.add_argument("--host-devices", type=int, default=1,
                    help="split each batch over this many XLA host devices (one per core)")
    ap.add_argument("--car", choices=("default", "tyre_slip", "dynamic"), default="default",
                    help="the JAX car option to time (sim_track.car: with_tyre_slip, "
                    "with_dynamics); other than default, the default car is timed too at batch "
                    "1024 in the same process and the ratio written (sim_steps_CAR.json)")
    args = ap.parse_args(argv)
    if args.host_devices > 1:  # before the CPU backend starts
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={args.host_devices}")
    env = SimTrackEnv()
    car_kw = {} if args.car == "default" else {args.car: True}
    params = env.default_params(args.track, max_steps=5000, random_start=True, **car_kw)
    batches = (1, 8, 64, 1024) if args.quick else (1, 8, 64, 1024, 4096)
    repeats = 3 if args.quick else 5
    rows = []
    load0 = os.getloadavg()
    for b in batches:
        steps = _steps(b, args.quick)
        devices = args.host_devices if b % args.host_devices == 0 else 1
        fn = _rollout_fn(env, params, b, steps, devices)
        sec, cpu = _time(fn, jax.random.key(0), repeats)
        rate = b * steps / sec
        rows.append({"batch": b, "host_devices": devices, "steps": steps, "seconds_median": sec,
                     "cpu_seconds_median": cpu, "car_steps_per_s": rate,
                     "car_steps_per_cpu_s": b * steps / cpu})
        print(f"batch {b:5d}: {rate:12,.0f} car-steps/s  ({steps} steps in {sec:.3f} s; "
              f"{b * steps / cpu:,.0f} per CPU-second)")
    baseline = None
    if car_kw:  # the default car at batch 1024, same process, for the ratio
        b = 1024
        steps = _steps(b, args.quick)
        plain = env.default_params(args.track, max_steps=5000, random_start=True)
        sec, _ = _time(_rollout_fn(env, plain, b, steps), jax.random.key(0), repeats)
        rate = next(r["car_steps_per_s"] for r in rows if r["batch"] == b)
        baseline = {"batch": b, "default_car_steps_per_s": b * steps / sec,
                    "ratio": rate / (b * steps / sec)}
        print(f"default car, batch 1024: {b * steps / sec:12,.0f} car-steps/s; "
              f"{args.car} / default: {baseline['ratio']:.3f}")
    prof = _profile(env, params, 1024, 50 if args.quick else 200, repeats)
    for k, v in prof.items():
        print(f"  {k:14s} {v}")
    result = {
        "benchmark": "sim_steps", "track": args.track, "quick": args.quick,
        "host_devices": args.host_devices, "car": args.car, "rows": rows,
        "baseline_default_car": baseline, "profile_batch_1024": prof,
        "targets": {"batch_1024": 500_000, "batch_1": 20_000},
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "jax": jax.__version__, "backend": jax.default_backend(),
                    "loadavg_before": load0, "loadavg_after": os.getloadavg()},
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "note": "shared machine; loadavg shows other engineers' load",
    }
    out = RESULTS if args.host_devices == 1 else RESULTS.with_name(
        f"sim_steps_{args.host_devices}dev.json")
    if car_kw:
        out = out.with_name(out.stem + f"_{args.car}.json")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json_text(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
