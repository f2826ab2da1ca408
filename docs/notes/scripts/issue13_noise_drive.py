"""Issue 13: an untrained agent's exploration on both backends (what a short training sees).

The annealed noise at eps 1 around an untrained actor's output (0, 0.5, 0.5): steer 0.3 N,
accel 0.5 + 0.1 N, brake -0.1 + 0.05 N (clipped), numpy seed 0, on Aalborg under the
reference rules (episodes end only backwards or after 10,000 steps), N steps in all;
per-episode steps, reward, steps below 5 km/h and off the road, distance.

    python docs/notes/scripts/issue13_noise_drive.py torcs 20000
    python docs/notes/scripts/issue13_noise_drive.py jax 20000 [walls] [dyn] [np100]

``np100``: with the no-progress rule too (5 km/h for 100 steps ends an episode).
"""
import sys

import numpy as np

backend, n_total = sys.argv[1], int(sys.argv[2])
rules = {"rules": "reference", "max_steps": 10_000,
         "no_progress_steps": 100 if "np100" in sys.argv else None}
if backend == "torcs":
    from torcs_bridge.gym_env import TorcsEnv

    env = TorcsEnv("aalborg", **rules)
else:
    from sim_track.gym import SimTrackGymEnv

    env = SimTrackGymEnv("aalborg", walls="walls" in sys.argv, dynamic="dyn" in sys.argv,
                         **rules)
rng = np.random.default_rng(0)
steps, eps = 0, []
while steps < n_total:
    obs, _ = env.reset(seed=len(eps))
    ret, k, slow, off, dist, term = 0.0, 0, 0, 0, 0.0, False
    while not term and steps + k < n_total:
        a = np.array([0.3 * rng.standard_normal(), 0.5 + 0.1 * rng.standard_normal(),
                      -0.1 + 0.05 * rng.standard_normal()], np.float32)
        obs, r, term, trunc, info = env.step(np.clip(a, [-1, 0, 0], [1, 1, 1]))
        ret, k = ret + r, k + 1
        slow, off = slow + (obs[21] * 300 < 5), off + (abs(obs[20]) > 1)
        dist = info.get("distance_raced", dist)
        term = term or trunc
    steps += k
    eps.append((k, ret, slow, off, float(dist)))
    print(f"  steps {k} reward {ret:.0f} slow {slow} off {off} distance {dist:.0f} m")
tot = np.array(eps).sum(0)
print(f"{' '.join(sys.argv[1:])}: steps {tot[0]:.0f} reward {tot[1]:.0f} slow "
      f"{tot[2] / tot[0]:.2f} off {tot[3] / tot[0]:.2f} distance {tot[4]:.0f} m")
