"""The gymnasium wrapper passes gymnasium's env checker; render writes a PNG."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim_track.gym  # noqa: F401  (registers the ids)
from sim_track.render import render
from sim_track.tracks import load_track


@pytest.mark.parametrize("env_id", ["SimTrack-Aalborg-v0", "SimTrack-Alpine1-v0"])
def test_check_env(env_id):
    env = gymnasium.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (29,) and env.observation_space.contains(obs)
    total = 0.0
    for _ in range(100):
        obs, r, term, trunc, info = env.step(np.array([0.0, 1.0, 0.0], np.float32))
        total += info["distance"]
        assert env.observation_space.contains(obs)
    assert total > 5.0 and not term and not trunc


def test_gym_episode_ends_off_track_and_renders():
    env = sim_track.gym.SimTrackGymEnv("aalborg", render_mode="rgb_array")
    env.reset(seed=1)
    for _ in range(500):
        obs, r, term, trunc, info = env.step(np.array([1.0, 1.0, 0.0], np.float32))
        if term:
            break
    assert term and obs[20] > 1.0
    img = env.render()
    assert img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8
    assert img.std() > 5  # not a blank frame


def test_render_png(tmp_path):
    tr = load_track("alpine-1")
    xy = np.stack([np.asarray(tr.x[:300]), np.asarray(tr.y[:300])], 1)
    out = render(tr, tmp_path / "a.png", xy, np.linspace(0, 200, 300), title="Alpine-1")
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000


def test_render_mode_is_validated():
    with pytest.raises(ValueError, match="rgb_array"):
        sim_track.gym.SimTrackGymEnv("aalborg", render_mode="human")
