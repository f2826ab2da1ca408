"""Does DDPG learn to drive? Greedy laps after a ladder of training budgets, on the JAX car.

    python -m benchmarks.learning [--quick] [--variants a,b] [--budgets 50000,100000,...]

For each exploration/episode-rule variant and each hyperparameter set (the reference set of
Lillicrap and the paper's reported optimum), several seeds train as one population on
Aalborg (the JAX car, start line, `--nets` networks, Table 3 by default). After each budget
of the ladder every whale's actor drives greedily from the start line, up to 10,000 steps,
on Aalborg and on Alpine-1 (the JAX car is deterministic from the start line: one episode
says it all). "Lap completed" means a whole lap of Aalborg (2,587.5 m) before the episode
ended. `--sb3` adds Stable-Baselines3's DDPG on the same gymnasium env (`SimTrack-Aalborg-v0`,
its default hyperparameters but the reference learning rates/gamma/tau/batch, Table 3 nets)
at one budget, 2 seeds, as the peer (needs `pip install -e ".[bench]"`).

Writes benchmarks/results/learning.json (`runs`: one entry per variant, hparams, seed and
budget) and benchmarks/results/learning.png (distance per training episode vs env steps).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time
from pathlib import Path
from typing import Any

from ddpg_jax.config import HP_NAMES, REFERENCE_HP
from woa_jax.experiment.runstore import json_text

RESULTS = Path(__file__).parent / "results"


def lap_m(track: str) -> float:
    """A lap of a shipped track (m), from sim_track's parsed centreline."""
    from sim_track.tracks import load_track

    return float(load_track(track).length)

HPARAMS = {
    "reference": dict(REFERENCE_HP),
    "paper_optimum": dict(actor_lr=7e-4, critic_lr=4.6e-3, gamma=0.96, tau=6.7e-3,
                          batch_size=50),
    # the reference set with a longer horizon (the wide space's gamma reaches 0.999): at
    # 0.99 what lies 2 s (100 steps) ahead weighs 0.37 and 10 s ahead 0.007; at 0.999, 0.90
    # and 0.61
    "reference_gamma_0.995": dict(REFERENCE_HP, gamma=0.995),
    "reference_gamma_0.999": dict(REFERENCE_HP, gamma=0.999),
}
TORCS_NOISE = dict(ou_theta=(0.6, 1.0, 1.0), ou_mu=(0.0, 0.5, -0.1), ou_sigma=(0.3, 0.1, 0.05))
FLYING = {"flying_start_kmh": 150.0}  # sim_track.env.flying_starts
# name -> (DDPGConfig fields, env default_params fields, training episode cap)
VARIANTS: dict[str, tuple[dict, dict, int]] = {
    # the pipeline's noise before issue 16: an OU state with the TORCS means added to the
    # actor, 2,000-step episodes; persistent unless --explore-steps is given (which applies
    # to every variant)
    "ou_torcs": (dict(noise="ou", **TORCS_NOISE), {}, 2_000),
    # Lillicrap's OU (theta 0.15, sigma 0.2, mean 0), annealed
    "ou_lillicrap_annealed": (dict(noise="ou", ou_theta=(0.15,) * 3, ou_mu=(0.0,) * 3,
                                   ou_sigma=(0.2,) * 3, explore_steps=True), {}, 10_000),
    # the reference code's annealed noise, the paper's episode rules
    "annealed": (dict(noise="annealed", **TORCS_NOISE), {}, 10_000),
    # ... and the reference code's rules (off the road does not end an episode)
    "annealed_ref_rules": (dict(noise="annealed", **TORCS_NOISE), {"rules": "reference"},
                           10_000),
    # ... and the reference code's commented-out stochastic brake
    "annealed_ref_rules_brake": (dict(noise="annealed", stochastic_brake=0.1, **TORCS_NOISE),
                                 {"rules": "reference"}, 10_000),
    # all of the above, fan-in output init, random starts (JAX car)
    "ref_rules_brake_rs": (dict(noise="annealed", stochastic_brake=0.1, final_init="fan_in",
                                **TORCS_NOISE), {"rules": "reference", "random_start": True},
                           10_000),
    # the annealed noise without the pull of the steer towards 0 (theta 0 on steer: at eps 1
    # the reference form's 0.4 a + 0.3 N caps the mean steer at 0.4, a 17.6 m radius,
    # wider than Aalborg's first corner of ~12 m)
    "annealed_steer_free": (dict(noise="annealed", **{**TORCS_NOISE, "ou_theta": (0.0, 1.0,
                                                                                1.0)}), {},
                            10_000),
    # ... with the actor's pre-activation penalty (no saturated heads: no greedy standstill)
    "steer_free_preact": (dict(noise="annealed", actor_preact_penalty=1.0,
                               **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), {}, 10_000),
    # ... with the stochastic brake (p 0.1) but no penalty
    "steer_free_brake": (dict(noise="annealed", stochastic_brake=0.1,
                              **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), {}, 10_000),
    # ... with both the penalty and the stochastic brake
    "steer_free_preact_brake": (dict(noise="annealed", actor_preact_penalty=1.0,
                                     stochastic_brake=0.1,
                                     **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), {},
                                10_000),
    # ... with TD3's target policy smoothing (0.2 x half-range, clip 0.5; ddpg_jax.losses)
    "sfpb_smooth": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                         target_noise=0.2, **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}),
                    {}, 10_000),
    # ... with TD3's clipped double-Q only (twin critics, the TD target takes the smaller)
    "sfpb_twin": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                       twin_critics=True, **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}),
                  {}, 10_000),
    # ... with all of TD3 (Fujimoto et al. 2018): twin critics, target smoothing 0.2, the
    # actor and targets updated every second step
    "sfpb_td3": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                      twin_critics=True, policy_delay=2, target_noise=0.2,
                      **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), {}, 10_000),
    # ... with 5-step TD targets (ddpg_jax.replay.buffer_sample_nstep; as D4PG's n = 5)
    "sfpb_n5": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                     n_step=5, **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), {}, 10_000),
    # ... TD3 with 5-step TD targets
    "sfpb_td3_n5": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                         twin_critics=True, policy_delay=2, target_noise=0.2, n_step=5,
                         **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), {}, 10_000),
    # ... with one tanh pedal for accel and brake (ddpg_jax.networks.actor_output): the
    # penalty keeps two sigmoid heads off 0, and a brake of 0.02 holds the car at a shift
    "sfpb_pedal": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                        pedal_head=True, **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), {},
                   10_000),
    # ... TD3 with the pedal
    "sfpb_td3_pedal": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                            twin_critics=True, policy_delay=2, target_noise=0.2,
                            pedal_head=True, **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}),
                       {}, 10_000),
    # "flying" random starts (JAX car only): training episodes start at one of 1,024 points
    # of Aalborg at 0-150 km/h (sim_track.env), so the critic sees the corners at many speeds
    "sfpb_fly": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                      **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}), FLYING, 10_000),
    # ... with the one tanh pedal
    "sfpb_pedal_fly": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                            pedal_head=True, **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}),
                       FLYING, 10_000),
    # the pedals' N correlated over 25 steps (0.5 s; ddpg_jax.noise), the brake's sigma
    # doubled (0.1) so that sustained braking is explored; steer noise white as before
    "sfpb_corr": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                       noise_corr_steps=(0.0, 25.0, 25.0),
                       **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0),
                          "ou_sigma": (0.3, 0.1, 0.1)}), {}, 10_000),
    # ... with the one tanh pedal
    "sfpb_pedal_corr": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                             pedal_head=True, noise_corr_steps=(0.0, 25.0, 25.0),
                             **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0),
                                "ou_sigma": (0.3, 0.1, 0.1)}), {}, 10_000),
    # steer_free_preact_brake under the reference code's rules: off the road does not end
    # the episode (the JAX car's verge to the barrier stand-in, Eq. 15's -Vx|trackPos| makes
    # it cost), no progress for 100 steps does (as "paper"); greedy figures under both
    "sfpb_ref_rules": (dict(noise="annealed", actor_preact_penalty=1.0, stochastic_brake=0.1,
                            **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}),
                       {"rules": "reference", "no_progress_steps": 100}, 10_000),
    # ... with the one tanh pedal
    "sfpb_pedal_ref_rules": (dict(noise="annealed", actor_preact_penalty=1.0,
                                  stochastic_brake=0.1, pedal_head=True,
                                  **{**TORCS_NOISE, "ou_theta": (0.0, 1.0, 1.0)}),
                             {"rules": "reference", "no_progress_steps": 100}, 10_000),
    # the annealed noise with brake bursts (ddpg_jax.noise; not in the reference code)
    "annealed_bursts": (dict(noise="annealed", brake_burst_rate=0.01, **TORCS_NOISE), {},
                        10_000),
    # the annealed noise with the actor's pre-activation penalty (ddpg_jax.losses)
    "annealed_preact": (dict(noise="annealed", actor_preact_penalty=1.0, **TORCS_NOISE), {},
                        10_000),
    # the annealed noise, rewards scaled by 1/100 for learning (Q ~ 10^2 instead of 10^4)
    "annealed_rscale": (dict(noise="annealed", reward_scale=0.01, **TORCS_NOISE), {}, 10_000),
    # both
    "annealed_bursts_preact": (dict(noise="annealed", brake_burst_rate=0.01,
                                    actor_preact_penalty=1.0, **TORCS_NOISE), {}, 10_000),
}
DEFAULT_VARIANTS = ("ou_torcs", "annealed", "steer_free_preact_brake")


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    """The command line."""
    ap = argparse.ArgumentParser(prog="python -m benchmarks.learning", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true",
                    help="64-unit nets, the reference set, 2 seeds, budgets 10k/20k, the "
                    "annealed variant only (a minute or two; the plumbing, not the acceptance)")
    ap.add_argument("--variants", default=None,
                    help=f"comma list of {', '.join(VARIANTS)}; none: only --sb3")
    ap.add_argument("--hparams", default="reference,paper_optimum",
                    help=f"comma list of {', '.join(HPARAMS)}")
    ap.add_argument("--budgets", default=None, help="comma list of env steps per whale "
                    "(default 50000,100000,200000,300000)")
    ap.add_argument("--seeds", type=int, default=None, help="seeds per set (default 3)")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds first-seed .. first-seed+seeds-1 (to split seeds over "
                    "processes, then --merge)")
    ap.add_argument("--nets", default="table3", help="table3 (300/300, 600/600) or a width "
                    "used for every hidden layer, e.g. 64")
    ap.add_argument("--explore-steps", type=int, default=None,
                    help="annealing length (default: half the largest budget)")
    ap.add_argument("--final-init", default=None, help="output-layer init: a float or fan_in "
                    "(default: Table 3's 3e-3)")
    ap.add_argument("--warmup-actions", default=None, choices=("policy", "uniform"))
    ap.add_argument("--no-progress-steps", type=int, default=None,
                    help="override the rules' no-progress rule (0 = off)")
    ap.add_argument("--stochastic-brake", type=float, default=None,
                    help="override the variant's stochastic-brake probability")
    ap.add_argument("--brake-burst-rate", type=float, default=None,
                    help="override the variant's brake-burst rate (per step, times eps)")
    ap.add_argument("--brake-burst-steps", type=int, default=None, help="a burst's length")
    ap.add_argument("--brake-burst", default=None,
                    help="a burst's brake (theta,mu,sigma), e.g. 1,0.5,0.2")
    ap.add_argument("--reward-scale", type=float, default=None,
                    help="override the replay's reward scale (learning only)")
    ap.add_argument("--preact-penalty", type=float, default=None,
                    help="override the actor's pre-activation penalty")
    ap.add_argument("--target-noise", type=float, default=None,
                    help="override TD3's target policy smoothing (x half-range; 0 = off)")
    for name_ in ("theta", "mu", "sigma"):
        ap.add_argument(f"--ou-{name_}", default=None,
                        help=f"override the noise's {name_} (steer,accel,brake)")
    ap.add_argument("--backend", default="jaxsim", choices=("jaxsim", "torcs"),
                    help="train on the JAX car (default) or on real TORCS (lockstep; the "
                    "greedy runs are then on both, see --torcs-validate)")
    ap.add_argument("--random-start", action="store_true",
                    help="training episodes start anywhere on Aalborg (greedy evaluation "
                    "still from the start line)")
    ap.add_argument("--flying-start", type=float, default=None, metavar="KMH",
                    help="training episodes start at one of 1,024 points of Aalborg, rolling "
                    "at 0..KMH km/h (JAX car only; greedy evaluation still from the line)")
    ap.add_argument("--gear-down-margin", type=float, default=0.0, metavar="KMH",
                    help="the gearbox's hysteresis in both backends (sim_track.gearbox): shift "
                    "down only this far below a threshold (default 0: gym_torcs' rule)")
    ap.add_argument("--tyre-slip", action="store_true",
                    help="the JAX car with its tyre slip (yaw lag, front-tyre scrub, brake lock: "
                    "sim_track.car.with_tyre_slip; a weaving steer costs speed, as in TORCS)")
    ap.add_argument("--dynamic-car", action="store_true",
                    help="the JAX car with its dynamic bicycle (axle tyre forces from TORCS's "
                    "magic formula, yaw inertia: sim_track.car.with_dynamics)")
    ap.add_argument("--walls", action="store_true",
                    help="TORCS's walls on the JAX car (sim_track.walls): a car slides along "
                    "the track's barriers instead of ending its episode past |trackPos| 1.6 "
                    "under the reference rules")
    ap.add_argument("--car-spread", type=float, default=None, metavar="S",
                    help="train on a randomised JAX car: each episode scales the constants of "
                    "sim_track.car.SPREAD_FIELDS (DYNAMIC_SPREAD_FIELDS with --dynamic-car) by "
                    "U(1-S, 1+S) each (greedy evaluation on the nominal car; default: off)")
    ap.add_argument("--buffer", type=int, default=100_000, metavar="N",
                    help="replay capacity per whale (default 100,000, the paper's)")
    ap.add_argument("--starts", type=int, default=0, metavar="K",
                    help="also drive each actor greedily from K starts at rest 0, 2, 4, ... m "
                    "past the line (JAX car): the rows get how many lap Aalborg and how many "
                    "drive >= 3,000 m of Alpine-1, under the paper's rules whatever the variant's "
                    "(0 = off)")
    ap.add_argument("--torcs-validate", action="store_true",
                    help="also drive the final actors greedily in real TORCS (Aalborg and "
                    "Alpine-1; needs python -m torcs_bridge.install)")
    ap.add_argument("--sb3", action="store_true", help="add the SB3 DDPG peer")
    ap.add_argument("--sb3-steps", type=int, default=100_000)
    ap.add_argument("--sb3-seeds", default="0,1", help="the peer's seeds (comma list)")
    ap.add_argument("--out", default=str(RESULTS / "learning.json"))
    ap.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                    help="only combine these result files into --out (with its .md, .png)")
    ap.add_argument("--tag", default="", help="a label stored with every run")
    ap.add_argument("--save-agents", action="store_true",
                    help="after each budget, write the population's agents (ddpg_jax."
                    "save_agent) next to --out as NAME_VARIANT_STEPS.agent.msgpack")
    return ap.parse_args(argv)


def nets(arg: str) -> tuple[tuple[int, ...], tuple[int, int]]:
    """(actor widths, critic widths) from --nets."""
    if arg == "table3":
        return (300, 300), (600, 600)
    w = int(arg)
    return (w, w), (w, w)


def car_options(args: Any) -> dict:
    """The env keywords of the car options given: the gearbox's hysteresis (both backends)
    and the JAX car's tyre slip, dynamic bicycle or walls (``torcs_options`` drops those for
    TORCS)."""
    m = getattr(args, "gear_down_margin", 0.0)
    return ({"gear_down_margin_kmh": m} if m else {}) | (
        {"tyre_slip": True} if getattr(args, "tyre_slip", False) else {}) | (
        {"dynamic": True} if getattr(args, "dynamic_car", False) else {}) | (
        {"walls": True} if getattr(args, "walls", False) else {})


def torcs_options(env_kw: dict) -> dict:
    """``env_kw`` without the JAX car's own options (``sim_track.env.JAX_CAR_OPTIONS``)."""
    from sim_track.env import JAX_CAR_OPTIONS

    return {k: v for k, v in env_kw.items() if k not in JAX_CAR_OPTIONS}


def greedy(actors: Any, cfg: Any, track: str, env_kw: dict, max_steps: int = 10_000,
           offsets_m: Any = None) -> dict[str, Any]:
    """One greedy episode per actor from the start line of `track` on the JAX car.

    The JAX car is deterministic from the start line, so one episode is the policy's
    result. Returns per actor: distance (m), total reward, steps, lap (a whole lap before
    the episode ended), off-road share of the steps (|trackPos| > 1), mean, top and last
    speed (km/h; the last is the speed at which an ended episode ended).

    ``offsets_m`` (K values): instead, one episode per actor from each of K starts at rest
    that many metres past the line (arrays [N, K]): a policy's result from nearby starts,
    where one rollout from the line is a single chaotic trajectory.
    """
    import jax
    import jax.numpy as jnp
    import numpy as np

    from sim_track.env import SimTrackEnv, with_starts

    env = SimTrackEnv()
    params = env.default_params(track=track, max_steps=max_steps, **env_kw)
    if offsets_m is None:
        out = _rollout(env, cfg)(actors, params, max_steps)
    else:
        k = len(offsets_m)
        n = int(jax.tree_util.tree_leaves(actors)[0].shape[0])
        params = with_starts(params, jnp.asarray(offsets_m, jnp.float32))
        tiled = jax.tree_util.tree_map(lambda x: jnp.repeat(x, k, axis=0), actors)
        out = _rollout(env, cfg, indexed=True)(tiled, params, max_steps,
                                               jnp.tile(jnp.arange(k), n))
        out = {key: v.reshape(n, k) for key, v in out.items()}
    out = {k: np.asarray(v) for k, v in jax.device_get(out).items()}
    steps = np.maximum(out["steps"], 1)
    return {"distance_m": out["distance"].astype(float), "reward": out["reward"].astype(float),
            "steps": out["steps"].astype(int), "lap": out["distance"] >= lap_m(track),
            "offroad_share": out["offroad"] / steps, "mean_kmh": out["speed"] / steps,
            "max_kmh": out["max_kmh"].astype(float), "end_kmh": out["end_kmh"].astype(float)}


_ROLLOUTS: dict = {}


def _rollout(env: Any, cfg: Any, indexed: bool = False) -> Any:
    """A jitted greedy rollout of N actors for at most max_steps steps (no auto-reset);
    ``indexed``: actor i starts at start ``start_idx[i]`` of the params' table."""
    import functools

    import jax
    import jax.numpy as jnp

    from ddpg_jax.networks import actor_apply

    if (env, cfg, indexed) in _ROLLOUTS:
        return _ROLLOUTS[(env, cfg, indexed)]

    @functools.partial(jax.jit, static_argnums=2)
    def run(actors: Any, params: Any, max_steps: int, start_idx: Any = None) -> dict:
        n = jax.tree_util.tree_leaves(actors)[0].shape[0]
        if indexed:
            obs, st = jax.vmap(env.reset_at, in_axes=(0, None))(start_idx, params)
        else:
            obs, st = jax.vmap(env.reset, in_axes=(0, None))(
                jax.random.split(jax.random.key(0), n), params)

        def body(c: dict, _: Any) -> tuple[dict, None]:
            a = jax.vmap(actor_apply, in_axes=(0, 0, None))(actors, c["obs"], cfg)
            obs, st, r, term, trunc, info = jax.vmap(env.step, in_axes=(None, 0, 0, None))(
                jax.random.key(1), c["st"], a, params)
            live = c["live"].astype(jnp.float32)
            nxt = dict(obs=obs, st=st, live=c["live"] & ~(term | trunc),
                       distance=c["distance"] + live * info["distance"],
                       reward=c["reward"] + live * r, steps=c["steps"] + c["live"],
                       offroad=c["offroad"] + live * info["off_track"],
                       speed=c["speed"] + live * c["obs"][:, 21] * 300.0,
                       max_kmh=jnp.where(c["live"], jnp.maximum(c["max_kmh"],
                                                                c["obs"][:, 21] * 300.0),
                                         c["max_kmh"]),
                       end_kmh=jnp.where(c["live"], c["obs"][:, 21] * 300.0, c["end_kmh"]))
            return nxt, None

        z = jnp.zeros(n)
        c0 = dict(obs=obs, st=st, live=jnp.ones(n, bool), distance=z, reward=z,
                  steps=jnp.zeros(n, jnp.int32), offroad=z, speed=z, max_kmh=z, end_kmh=z)
        c = jax.lax.scan(body, c0, None, length=max_steps)[0]
        return {k: c[k] for k in ("distance", "reward", "steps", "offroad", "speed",
                                  "max_kmh", "end_kmh")}

    _ROLLOUTS[(env, cfg, indexed)] = run
    return run


def start_offsets(k: int) -> list[float]:
    """The K starts of the robust greedy figure: at rest, 0, 2, 4, ... m past the line."""
    return [2.0 * i for i in range(k)]


def greedy_from_starts(actors: Any, cfg: Any, env_kw: dict, k: int,
                       max_steps: int = 10_000) -> list[dict]:
    """Per actor, of K greedy episodes from the starts of :func:`start_offsets`: how many
    lap Aalborg, how many drive >= 3,000 m of Alpine-1, and the metres of each."""
    offs = start_offsets(k)
    a = greedy(actors, cfg, "aalborg", env_kw, max_steps, offs)
    b = greedy(actors, cfg, "alpine-1", env_kw, max_steps, offs)
    return [{"starts": k, "aalborg_laps_of_starts": int(a["lap"][i].sum()),
             "alpine_3000m_of_starts": int((b["distance_m"][i] >= ALPINE_BAR_M).sum()),
             "aalborg_m_of_starts": [round(float(v)) for v in a["distance_m"][i]],
             "alpine_m_of_starts": [round(float(v)) for v in b["distance_m"][i]]}
            for i in range(a["lap"].shape[0])]


def torcs_greedy(actors: Any, cfg: Any, track: str, env_kw: dict,
                 max_steps: int = 10_000) -> dict[str, Any]:
    """One greedy episode per actor in real TORCS (lockstep, deterministic) on `track`."""
    import jax
    import numpy as np

    import torcs_bridge
    from ddpg_jax.evaluate import evaluate

    n = int(jax.tree_util.tree_leaves(actors)[0].shape[0])
    benv, params = torcs_bridge.make_batch_env(track=track, max_steps=max_steps, n=n,
                                               purpose="validate", **torcs_options(env_kw))
    out = evaluate(jax.random.key(0), benv, params, actors, cfg, n_episodes=1)
    d = np.asarray(out["episode_distance"][:, 0], float)
    return {"distance_m": d, "reward": np.asarray(out["episode_reward"][:, 0], float),
            "lap": d >= lap_m(track)}


def train_variant(name: str, args: argparse.Namespace, budgets: list[int], seeds: int,
                  hp_names: list[str], on_budget: Any = None) -> tuple[list[dict], dict]:
    """Train one variant's population, evaluating greedily after each budget.

    ``on_budget(runs)`` is called with this variant's runs so far after each budget.
    """
    import jax
    import numpy as np

    import ddpg_jax
    from ddpg_jax import HParams
    from ddpg_jax.env_api import vmap_env
    from sim_track.env import SimTrackEnv, flying_starts

    ddpg_kw, env_kw, cap = VARIANTS[name]
    ddpg_kw, env_kw = dict(ddpg_kw), dict(env_kw)
    random_start = bool(env_kw.pop("random_start", False) or args.random_start)
    fly = env_kw.pop("flying_start_kmh", None)
    fly = args.flying_start if args.flying_start is not None else fly
    starts = {}
    if fly is not None:
        starts = flying_starts(fly)
        random_start = starts.pop("random_start")
    if args.backend == "torcs":
        random_start, starts = False, {}  # TORCS starts on the grid
    if ddpg_kw.get("noise") != "ou" or ddpg_kw.get("explore_steps") or args.explore_steps:
        ddpg_kw["explore_steps"] = args.explore_steps or max(budgets) // 2
    if args.final_init is not None:
        fi = args.final_init
        ddpg_kw["final_init"] = fi if fi == "fan_in" else float(fi)
    if args.warmup_actions:
        ddpg_kw["warmup_actions"] = args.warmup_actions
    if args.no_progress_steps is not None:
        env_kw = {**env_kw, "no_progress_steps": args.no_progress_steps}
    car_kw = car_options(args)  # every env of this variant, the evaluations' too
    env_kw = {**env_kw, **car_kw}
    if args.stochastic_brake is not None:
        ddpg_kw["stochastic_brake"] = args.stochastic_brake
    for field, v in (("brake_burst_rate", args.brake_burst_rate),
                     ("brake_burst_steps", args.brake_burst_steps),
                     ("actor_preact_penalty", args.preact_penalty),
                     ("reward_scale", args.reward_scale),
                     ("target_noise", args.target_noise)):
        if v is not None:
            ddpg_kw[field] = v
    if args.brake_burst:
        ddpg_kw["brake_burst"] = tuple(float(x) for x in args.brake_burst.split(","))
    for name_ in ("theta", "mu", "sigma"):
        v = getattr(args, f"ou_{name_}")
        if v:
            ddpg_kw[f"ou_{name_}"] = tuple(float(x) for x in v.split(","))
    actor_w, critic_w = nets(args.nets)
    whales = [(h, s) for h in hp_names for s in range(args.first_seed, args.first_seed + seeds)]
    n = len(whales)
    cfg = ddpg_jax.DDPGConfig(
        actor_hidden=actor_w, critic_hidden=critic_w, buffer_capacity=args.buffer,
        max_batch_size=max(HPARAMS[h]["batch_size"] for h in hp_names), warmup_steps=1_000,
        n_episodes=None, total_steps=max(budgets), max_episode_steps=cap,
        max_recorded_episodes=5_000, chunk_steps=5_000,
        lane_group=1 if args.backend == "jaxsim" else None, **ddpg_kw)
    if args.backend == "torcs":
        import torcs_bridge

        benv, params = torcs_bridge.make_batch_env(track="aalborg", max_steps=cap, n=n,
                                                   purpose="train", **torcs_options(env_kw))
    else:
        env = SimTrackEnv()
        benv = vmap_env(env)
        params = env.default_params(track="aalborg", max_steps=cap,
                                    random_start=random_start, **starts, **env_kw,
                                    car_spread=args.car_spread)
    tr = ddpg_jax.make_train(cfg, benv, params)
    hp = HParams.create(*([HPARAMS[h][k] for h, _ in whales] for k in HP_NAMES))
    keys = jax.vmap(lambda s: jax.random.fold_in(jax.random.key(2026), s))(
        np.array([s for _, s in whales]))
    st = tr.init(jax.random.key_data(keys), hp)
    runs, t0 = [], time.perf_counter()
    shown = t0
    for b in sorted(budgets):
        while (done := int(np.min(tr.progress(st)["steps"]))) < b:
            st = tr.run_chunk(st)
            if time.perf_counter() - shown > 60:  # progress on long runs
                shown = time.perf_counter()
                print(f"  {name}: {done:,} / {max(budgets):,} steps per whale, "
                      f"{n * done / (shown - t0):,.0f} whale-steps/s", flush=True)
        wall = time.perf_counter() - t0
        res = tr.results(st)
        ev_a = greedy(st.learner.actor, cfg, "aalborg", env_kw)
        ev_b = greedy(st.learner.actor, cfg, "alpine-1", env_kw)
        strict = {} if env_kw == car_kw else (greedy(st.learner.actor, cfg, "aalborg", car_kw),
                                              greedy(st.learner.actor, cfg, "alpine-1", car_kw))
        robust = (greedy_from_starts(st.learner.actor, cfg, car_kw, args.starts)
                  if args.starts else [{}] * n)
        for i, (h, s) in enumerate(whales):
            dist = res["episode_distance"][i][res["episode_mask"][i]]
            runs.append({
                "impl": "ddpg_jax", "variant": name, "hparams": h, "seed": s,
                "steps": int(b), "wall_s": round(wall, 1),
                "aalborg_greedy_distance_m": round(float(ev_a["distance_m"][i]), 1),
                "aalborg_lap_completed": bool(ev_a["lap"][i]),
                "aalborg_greedy_steps": int(ev_a["steps"][i]),
                "aalborg_offroad_share": round(float(ev_a["offroad_share"][i]), 4),
                "aalborg_mean_kmh": round(float(ev_a["mean_kmh"][i]), 1),
                "aalborg_max_kmh": round(float(ev_a["max_kmh"][i]), 1),
                "aalborg_end_kmh": round(float(ev_a["end_kmh"][i]), 1),
                "alpine_mean_kmh": round(float(ev_b["mean_kmh"][i]), 1),
                "alpine_greedy_distance_m": round(float(ev_b["distance_m"][i]), 1),
                "alpine_greedy_reward": round(float(ev_b["reward"][i]), 1),
                "alpine_offroad_share": round(float(ev_b["offroad_share"][i]), 4),
                **({} if not strict else {
                    "paper_rules_aalborg_distance_m": round(float(
                        strict[0]["distance_m"][i]), 1),
                    "paper_rules_aalborg_lap_completed": bool(strict[0]["lap"][i]),
                    "paper_rules_alpine_distance_m": round(float(
                        strict[1]["distance_m"][i]), 1)}),
                **robust[i],
                "max_training_distance_m": round(float(dist.max()) if dist.size else 0.0, 1),
                "training_episodes": int(res["episodes"][i]),
                "nets": args.nets, "tag": args.tag, "backend": args.backend,
                "config": {k: v for k, v in ddpg_kw.items()} | env_kw | (
                    {"car_spread": args.car_spread} if args.car_spread else {}) | {
                    "buffer_capacity": args.buffer,
                    "episode_cap": cap, "random_start": random_start, **starts},
            })
            r = runs[-1]
            print(f"{name:22s} {h:14s} seed {s} {b:>7,} steps {wall:7.0f}s  Aalborg "
                  f"{r['aalborg_greedy_distance_m']:7.0f} m lap={r['aalborg_lap_completed']!s:5}"
                  f" ({r['aalborg_max_kmh']:.0f} km/h top, {r['aalborg_end_kmh']:.0f} at the "
                  f"end) Alpine-1 {r['alpine_greedy_distance_m']:7.0f} m  train max "
                  f"{r['max_training_distance_m']:6.0f} m  ({r['training_episodes']} ep)",
                  flush=True)
        if on_budget is not None:
            on_budget(runs)
        if args.save_agents:
            from ddpg_jax.checkpoint import agent_from_state, save_agent

            out = Path(args.out)
            save_agent(out.with_name(f"{out.stem}_{name}_{b}.agent.msgpack"),
                       agent_from_state(st, cfg, env=car_kw))
    if args.torcs_validate:
        for track, key in (("aalborg", "torcs_aalborg"), ("alpine-1", "torcs_alpine")):
            ev = torcs_greedy(st.learner.actor, cfg, track, env_kw)
            for i, r in enumerate(runs[-n:]):
                r[f"{key}_greedy_distance_m"] = round(float(ev["distance_m"][i]), 1)
                r[f"{key}_greedy_reward"] = round(float(ev["reward"][i]), 1)
                if track == "aalborg":
                    r["torcs_aalborg_lap_completed"] = bool(ev["lap"][i])
        for r in runs[-n:]:
            print(f"  TORCS greedy {r['hparams']:14s} seed {r['seed']}: Aalborg "
                  f"{r['torcs_aalborg_greedy_distance_m']:7.0f} m, Alpine-1 "
                  f"{r['torcs_alpine_greedy_distance_m']:7.0f} m", flush=True)
    res = tr.results(st)
    curves = {}
    for i, (h, s) in enumerate(whales):
        m = res["episode_mask"][i]
        curves[f"{name}/{h}/{s}"] = {
            "steps": np.cumsum(res["episode_steps"][i][m]).tolist(),
            "distance_m": np.round(res["episode_distance"][i][m], 1).tolist()}
    return runs, curves


def sb3_peer(steps: int, seeds: list[int], args: argparse.Namespace) -> list[dict]:
    """SB3's DDPG on SimTrack-Aalborg-v0 (reference hyperparameters, Table 3 nets)."""
    import numpy as np

    try:
        from stable_baselines3 import DDPG
        from stable_baselines3.common.noise import OrnsteinUhlenbeckActionNoise
    except ImportError as err:
        raise SystemExit(f"--sb3 needs stable-baselines3: pip install -e '.[bench]' ({err})"
                         ) from err
    import gymnasium
    import torch

    import sim_track.gym  # noqa: F401  (registers the envs)

    torch.set_num_threads(1)  # small nets: threads only contend (as the JAX side, one core)

    actor_w, critic_w = nets(args.nets)
    runs = []
    for s in seeds:
        env = gymnasium.make("SimTrack-Aalborg-v0", max_steps=10_000)
        noise = OrnsteinUhlenbeckActionNoise(np.zeros(3), 0.2 * np.ones(3))
        model = DDPG("MlpPolicy", env, learning_rate=REFERENCE_HP["actor_lr"],
                     gamma=REFERENCE_HP["gamma"], tau=REFERENCE_HP["tau"],
                     batch_size=REFERENCE_HP["batch_size"], buffer_size=100_000,
                     learning_starts=1_000,
                     action_noise=noise, seed=s, verbose=0, device="cpu",
                     policy_kwargs=dict(net_arch=dict(pi=list(actor_w), qf=list(critic_w))))
        t0 = time.perf_counter()
        model.learn(total_timesteps=steps)
        wall = time.perf_counter() - t0
        out = {}
        for track, env_id in (("aalborg", "SimTrack-Aalborg-v0"),
                              ("alpine-1", "SimTrack-Alpine1-v0")):
            e = gymnasium.make(env_id, max_steps=10_000)
            obs, _ = e.reset(seed=0)
            dist, rew, done = 0.0, 0.0, False
            while not done:
                a, _ = model.predict(obs, deterministic=True)
                obs, r, term, trunc, info = e.step(a)
                dist += float(info["distance"])
                rew += float(r)
                done = term or trunc
            out[track] = (dist, rew)
        runs.append({"impl": "sb3_ddpg", "variant": "sb3_default_ou", "hparams": "reference",
                     "seed": s, "steps": steps, "wall_s": round(wall, 1),
                     "aalborg_greedy_distance_m": round(out["aalborg"][0], 1),
                     "aalborg_lap_completed": out["aalborg"][0] >= lap_m("aalborg"),
                     "alpine_greedy_distance_m": round(out["alpine-1"][0], 1),
                     "alpine_greedy_reward": round(out["alpine-1"][1], 1),
                     "max_training_distance_m": None, "nets": args.nets, "tag": args.tag})
        print(f"sb3 seed {s}: Aalborg {out['aalborg'][0]:.0f} m, Alpine-1 "
              f"{out['alpine-1'][0]:.0f} m ({wall:.0f}s)", flush=True)
    return runs


def plot(curves: dict, path: Path) -> None:
    """Distance per training episode vs env steps: one panel per run (tag, variant and
    hyperparameters), one colour per seed, the running mean of 10 episodes as a line."""
    import math

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    groups: dict[str, dict] = {}
    for name, c in curves.items():
        group, _, seed = name.rpartition("/")
        groups.setdefault(group or name, {})[seed] = c
    cols = min(4, max(1, len(groups)))
    rows = math.ceil(len(groups) / cols) or 1
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 2.8 * rows), squeeze=False,
                             sharey=True)
    lap = lap_m("aalborg")
    for ax, (group, seeds) in zip(axes.flat, groups.items(), strict=False):
        for seed, c in seeds.items():
            x, y = np.asarray(c["steps"], float), np.asarray(c["distance_m"], float)
            if not x.size:
                continue
            pts = ax.scatter(x, y, s=2, alpha=0.3)
            k = min(10, len(y))
            ax.plot(x[k - 1:], np.convolve(y, np.ones(k) / k, "valid"), lw=1.0,
                    color=pts.get_facecolor()[0], label=f"seed {seed}")
        ax.axhline(lap, color="k", ls="--", lw=0.7)
        ax.set_title(group, fontsize=7)
        ax.tick_params(labelsize=6)
        ax.legend(fontsize=5, loc="upper left")
    for ax in list(axes.flat)[len(groups):]:
        ax.set_visible(False)
    fig.supxlabel("env steps of the whale", fontsize=8)
    fig.supylabel("distance in the training episode (m)", fontsize=8)
    fig.suptitle("DDPG on Aalborg: distance per training episode (dots), running mean of 10 "
                 f"(lines); dashed: one lap ({lap:,.0f} m)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


ALPINE_BAR_M = 3_000.0  # issue 16's acceptance: a greedy lap of Aalborg and 3,000 m of Alpine-1


def meets_bar(run: dict) -> bool:
    """A whole greedy lap of Aalborg and at least 3,000 m of Alpine-1, on the JAX car,
    under the paper's rules (off the road ends the episode) where a run also has greedy
    figures under its variant's own rules."""
    if "paper_rules_aalborg_lap_completed" in run:
        return bool(run["paper_rules_aalborg_lap_completed"]) and (
            run.get("paper_rules_alpine_distance_m") or 0.0) >= ALPINE_BAR_M
    return bool(run.get("aalborg_lap_completed")) and (
        run.get("alpine_greedy_distance_m") or 0.0) >= ALPINE_BAR_M


def starts_cell(rs: list[dict]) -> str:
    """Each seed's laps of K starts ("3/8 / 0/8"), or - where not measured."""
    if not any(r.get("starts") for r in rs):
        return "-"
    return " / ".join(f"{r['aalborg_laps_of_starts']}/{r['starts']}" if r.get("starts")
                      else "-" for r in rs)


def summary_markdown(runs: list[dict]) -> str:
    """One row per (impl, backend, nets, variant, hparams, steps): each seed's greedy metres."""
    def cell(rs: list[dict], key: str, lap_key: str | None = None) -> str:
        vals = [r.get(key) for r in rs]
        if all(v is None for v in vals):
            return "-"
        out = []
        for r, v in zip(rs, vals, strict=True):
            lap = " (lap)" if lap_key and r.get(lap_key) else ""
            out.append("-" if v is None else f"{v:,.0f}{lap}")
        return " / ".join(out)

    groups: dict[tuple, list[dict]] = {}
    for r in runs:
        k = (r.get("tag", ""), r["impl"], r.get("backend", "jaxsim"), r.get("nets", ""),
             r["variant"], r["hparams"], (r.get("config") or {}).get("explore_steps", "-"),
             r["steps"])
        groups.setdefault(k, []).append(r)
    lines = ["| tag | impl | trained on | nets | variant | hparams | explore steps | steps | "
             "Aalborg greedy m (JAX car) | Alpine-1 greedy m (JAX car) | seeds at the bar | "
             "Aalborg m (TORCS) | Alpine-1 m (TORCS) | max training episode m | "
             "laps of K starts (Aalborg) |", "|---" * 15 + "|"]
    for k, rs in sorted(groups.items(), key=lambda kv: tuple(str(x) for x in kv[0][:7])
                        + (kv[0][7],)):
        rs = sorted(rs, key=lambda r: r["seed"])
        bar = sum(meets_bar(r) for r in rs)
        lines.append("| " + " | ".join([
            k[0] or "-", k[1], k[2], str(k[3]), k[4], k[5], str(k[6]), f"{k[7]:,}",
            cell(rs, "aalborg_greedy_distance_m", "aalborg_lap_completed"),
            cell(rs, "alpine_greedy_distance_m"), f"{bar} / {len(rs)}",
            cell(rs, "torcs_aalborg_greedy_distance_m", "torcs_aalborg_lap_completed"),
            cell(rs, "torcs_alpine_greedy_distance_m"),
            cell(rs, "max_training_distance_m"), starts_cell(rs)]) + " |")
    return "\n".join(lines) + "\n"


def merge(paths: list[str], out_path: Path) -> int:
    """Combine the JSON files of several runs into one (runs, curves, machines)."""
    runs, curves, parts = [], {}, []
    for p in paths:
        d = json.loads(Path(p).read_text())
        runs += d["runs"]
        if "parts" in d:  # an earlier merge: keep its parts and curve names
            curves.update(d.get("curves", {}))
            parts += d["parts"]
            continue
        curves.update({f"{d['runs'][0].get('tag', '')}:{k}" if d["runs"] else k: v
                       for k, v in d.get("curves", {}).items()})
        parts.append({"file": Path(p).name, "command": d.get("command"),
                      "machine": d.get("machine")})
    out = {"benchmark": "learning", "runs": runs, "curves": curves, "parts": parts}
    write_outputs(out, out_path)
    return 0


def write_outputs(out: dict, out_path: Path) -> None:
    """The JSON, the summary table (.md) and the learning-curve plot (.png)."""
    out_path.parent.mkdir(parents=True, exist_ok=True)
    out_path.write_text(json_text(out, indent=1) + "\n")
    table = summary_markdown(out["runs"])
    out_path.with_suffix(".md").write_text(
        "# benchmarks.learning: greedy distances per seed (lap: a whole lap of Aalborg)\n\n"
        + table)
    print(table)
    plot(out["curves"], out_path.with_suffix(".png"))
    print(f"wrote {out_path}, {out_path.with_suffix('.md')} and {out_path.with_suffix('.png')}")


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print each run, write the JSON and the plot."""
    args = parse_args(argv)
    if args.merge:
        return merge(args.merge, Path(args.out))
    from woa_jax.experiment.runtime import deterministic_cpu

    deterministic_cpu()
    from woa_jax.experiment.runstore import atomic_write_json
    from woa_jax.experiment.runtime import machine_info

    if args.quick:
        args.nets = "64" if args.nets == "table3" else args.nets
    if args.backend == "torcs":
        args.torcs_validate = True
        if args.flying_start is not None:
            raise SystemExit("--flying-start: only with --backend jaxsim (TORCS starts on "
                             "the grid)")
        if args.random_start:
            raise SystemExit("--random-start: only with --backend jaxsim (TORCS starts on "
                             "the grid; variants with random starts train from the grid)")
    if args.starts < 0:
        raise SystemExit(f"--starts: a number of starts >= 0 (0 = off), got {args.starts}")
    if args.quick and args.hparams == "reference,paper_optimum":
        args.hparams = "reference"
    budgets = [int(b) for b in (args.budgets or ("10000,20000" if args.quick else
                                                 "50000,100000,200000,300000")).split(",")]
    seeds = args.seeds or (2 if args.quick else 3)
    variants = (args.variants or ("annealed" if args.quick else ",".join(DEFAULT_VARIANTS))
                ).split(",")
    variants = [] if variants == ["none"] else variants
    hp_names = args.hparams.split(",")
    for v in variants:
        if v not in VARIANTS:
            raise SystemExit(f"--variants: unknown {v!r}; allowed: {', '.join(VARIANTS)}")
    for h in hp_names:
        if h not in HPARAMS:
            raise SystemExit(f"--hparams: unknown {h!r}; allowed: {', '.join(HPARAMS)}")
    out_path = Path(args.out)
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    runs, curves = [], {}
    partial = out_path.with_suffix(".partial.json")
    def save_partial(rs: list[dict]) -> None:
        # nothing lost on a crash: the finished variants' runs and this one's so far
        atomic_write_json(partial, {"runs": runs + rs})

    for v in variants:
        r, c = train_variant(v, args, budgets, seeds, hp_names, save_partial)
        runs += r
        curves.update(c)
    if args.sb3:
        runs += sb3_peer(args.sb3_steps, [int(x) for x in args.sb3_seeds.split(",")], args)
    out = {"benchmark": "learning", "quick": args.quick, "command": " ".join(
        ["python -m benchmarks.learning"] + (argv if argv is not None else
                                             __import__("sys").argv[1:])),
           "runs": runs, "curves": curves,
           "machine": {**machine_info(),
                       "date": datetime.datetime.now().isoformat(timespec="seconds"),
                       "load_avg_start": load0, "load_avg_end": os.getloadavg(),
                       "wall_s": round(time.perf_counter() - t0, 1)}}
    write_outputs(out, out_path)
    partial.unlink(missing_ok=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
