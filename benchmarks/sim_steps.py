"""Car-steps per second of sim_track with a scripted policy, inside one jitted lax.scan.

    python -m benchmarks.sim_steps [--quick]

Batch sizes 1, 8, 64, 1024, 4096 (vmap over cars); also a profile of where one step's time
goes (physics, localisation, rangefinders, full step) at batch 1024. Medians of repeats;
writes benchmarks/results/sim_steps.json.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from sim_track.car import car_step
from sim_track.env import SimTrackEnv, read_sensors
from sim_track.scripted import scripted_action
from sim_track.sensors import localise, rangefinders

RESULTS = Path(__file__).parent / "results" / "sim_steps.json"


def _rollout_fn(env: SimTrackEnv, params, batch: int, steps: int):
    def run(key):
        keys = jax.random.split(key, batch)
        obs, st = jax.vmap(env.reset, in_axes=(0, None))(keys, params)

        def body(carry, k):
            obs, st = carry
            ks = jax.random.split(k, batch)
            obs, st, r, term, trunc, info = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                ks, st, scripted_action(obs), params)
            return (obs, st), r.sum()

        (obs, st), rs = jax.lax.scan(body, (obs, st), jax.random.split(key, steps))
        return rs.sum() + obs.sum()

    return jax.jit(run)


def _time(fn, arg, repeats: int) -> float:
    jax.block_until_ready(fn(arg))  # compile + warm
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(arg))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _profile(env: SimTrackEnv, params, batch: int, steps: int, repeats: int) -> dict:
    """Seconds per batched step of each stage, each in its own jitted scan."""
    key = jax.random.key(1)
    obs, st = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, batch), params)
    act = jnp.tile(jnp.array([0.0, 0.5, 0.0]), (batch, 1))
    tr, ang = params.track, params.rangefinder_angles

    def scan(f):
        def run(c):
            def body(c, _):
                return f(c), None
            return jax.lax.scan(body, c, None, length=steps)[0]
        return jax.jit(run)

    physics = scan(lambda c: jax.vmap(car_step, in_axes=(0, 0, None, None))(
        c, act, params.car, params.dt))
    loc = scan(lambda c: c.replace(x=c.x + 1e-3 * jax.vmap(
        lambda cc, sg: localise(tr, sg, cc.x, cc.y)[2])(c, st.seg)))
    rays = scan(lambda c: c.replace(x=c.x + 1e-6 * jax.vmap(
        lambda cc, sg: rangefinders(tr, sg, cc.x, cc.y, cc.yaw, ang).sum())(c, st.seg)))
    sensors = scan(lambda c: c.replace(x=c.x + 1e-6 * jax.vmap(
        lambda cc, sg: read_sensors(tr, cc, sg, ang).track.sum())(c, st.seg)))
    full = scan(lambda c: jax.vmap(env.step, in_axes=(0, 0, 0, None))(
        jax.random.split(key, batch), c, act, params)[1])
    out = {}
    for name, fn, arg in (("physics", physics, st.car), ("localise", loc, st.car),
                          ("rangefinders", rays, st.car), ("sensors_total", sensors, st.car),
                          ("env_step", full, st)):
        out[name + "_us_per_car_step"] = 1e6 * _time(fn, arg, repeats) / (steps * batch)
    return out


def main(argv: list[str] | None = None) -> None:
    """Run the benchmark and write its JSON."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--track", default="aalborg")
    args = ap.parse_args(argv)
    env = SimTrackEnv()
    params = env.default_params(args.track, max_steps=5000, random_start=True)
    batches = (1, 8, 64, 1024) if args.quick else (1, 8, 64, 1024, 4096)
    repeats = 3 if args.quick else 5
    rows = []
    load0 = os.getloadavg()
    for b in batches:
        steps = max(200, min(4000, 400_000 // b)) if not args.quick else max(100, 100_000 // b // 2)
        fn = _rollout_fn(env, params, b, steps)
        sec = _time(fn, jax.random.key(0), repeats)
        rate = b * steps / sec
        rows.append({"batch": b, "steps": steps, "seconds_median": sec, "car_steps_per_s": rate})
        print(f"batch {b:5d}: {rate:12,.0f} car-steps/s  ({steps} steps in {sec:.3f} s)")
    prof = _profile(env, params, 1024, 50 if args.quick else 200, repeats)
    for k, v in prof.items():
        print(f"  {k:32s} {v:8.3f} us")
    result = {
        "benchmark": "sim_steps", "track": args.track, "quick": args.quick,
        "rows": rows, "profile_batch_1024": prof,
        "targets": {"batch_1024": 500_000, "batch_1": 20_000},
        "machine": {"cpu_count": os.cpu_count(), "platform": platform.platform(),
                    "jax": jax.__version__, "backend": jax.default_backend(),
                    "loadavg_before": load0, "loadavg_after": os.getloadavg()},
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "note": "shared machine; loadavg shows other engineers' load",
    }
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {RESULTS}")


if __name__ == "__main__":
    main()
