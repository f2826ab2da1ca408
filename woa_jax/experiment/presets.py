"""The experiment's presets: smoke, quick and paper (each a layer of config options)."""

from __future__ import annotations

from typing import Any

PRESET_NAMES = ("smoke", "quick", "paper")

PRESETS: dict[str, dict[str, Any]] = {
    # Plumbing only: tiny networks, every artefact in < 2 min on 2 cores.
    "smoke": dict(
        n_whales=2,
        n_iterations=1,
        episodes=3,
        max_steps=100,
        val_episodes=2,
        val_max_steps=80,
        n_seeds=1,
        actor_hidden=(32, 32),
        critic_hidden=(32, 32),
        buffer_size=1_000,
        warmup_steps=40,
        chunk_steps=20,
        explore_steps=200,
        checkpoint_every_s=0.0,
    ),
    # From benchmarks/learning.py on a 2-core CPU (docs/notes/issue-16.md): the recipe
    # (variant sfpb_ref_rules: no steer noise, the pre-activation penalty, the stochastic
    # brake, the reference code's episode rules, a 300k replay, annealed noise over 100k
    # steps) lapped Aalborg greedily with the reference set on 64-unit nets in 1 of 3 seeds
    # at 100k steps, 2 of 3 at 125k-150k; episodes long enough to lap (~3,000-7,000 steps).
    "quick": dict(
        n_whales=4,
        n_iterations=3,
        episodes=1000,  # unused: total_steps > 0 (a fixed step budget bounds the wall time)
        max_steps=10_000,
        total_steps=100_000,
        episode_rules="reference",
        val_episodes=10,
        val_max_steps=10_000,
        n_seeds=3,
        actor_hidden=(64, 64),
        critic_hidden=(64, 64),
        buffer_size=300_000,
        warmup_steps=1_000,
        chunk_steps=2_000,
        checkpoint_every_s=60.0,
        explore_steps=100_000,
        steer_theta=0.0,
        stochastic_brake=0.1,
        actor_preact_penalty=1.0,
    ),
    # Section 5.2 exactly (one WOA run: 8 whales x 10 iterations x 2000 episodes).
    "paper": dict(
        n_whales=8,
        n_iterations=10,
        episodes=2000,
        max_steps=100_000,
        val_episodes=10,
        val_max_steps=10_000,
        n_seeds=3,
        actor_hidden=(300, 300),
        critic_hidden=(600, 600),
        buffer_size=100_000,
        warmup_steps=1_000,
        chunk_steps=2_000,
        checkpoint_every_s=300.0,
    ),
}
