"""Real TORCS: handshake and a 2,000-step scripted episode on Aalborg (marked torcs)."""

from __future__ import annotations

import numpy as np

from sim_track import obs as sobs
from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge import protocol, scripted
from torcs_bridge.client import ScrClient
from torcs_bridge.launcher import RaceConfig, TorcsProcess

pytestmark = torcs_marks(120)


def test_handshake_and_first_message():
    proc = TorcsProcess(RaceConfig(track="aalborg"))
    try:
        cli = ScrClient(proc.port, alive=proc.alive)
        cli.identify(timeout_s=20)
        s = cli.recv_sensors()
        assert set(protocol.SENSOR_ARITY) <= set(s)
        assert s["curLapTime"][0] >= 0.0  # the pre-start second is driven inside the robot
        assert s["gear"][0] == 0 and abs(s["speedX"][0]) < 1.0
        assert abs(s["trackPos"][0]) < 0.1 and abs(s["angle"][0]) < 0.05
        assert all(0.0 < d <= 200.0 for d in s["track"])
        assert s["opponents"] == (200.0,) * 36 and s["racePos"] == (1.0,)
        assert cli.end_episode(wait_s=10)
        proc.proc.wait(10)
        assert proc.returncode() == 0
    finally:
        proc.close()


def test_scripted_2000_step_episode_on_aalborg():
    proc = TorcsProcess(RaceConfig(track="aalborg"))
    try:
        cli = ScrClient(proc.port, alive=proc.alive)
        cli.identify(timeout_s=20)
        v = cli.recv_core()
        rewards, obs = [], []
        for _ in range(2000):
            steer, accel, brake = scripted.follow_axis(v[0], v[20], v[21])
            cli.send(protocol.encode_action(steer, accel, brake, scripted.gear_for(v[21])))
            v = cli.recv_core()
            o = np.asarray(v[:29]) * SCALE
            obs.append(o)
            rewards.append(sobs.reward(v[21], v[0], v[20]))
            assert abs(v[20]) < 1.0, "the scripted car left the track"
        obs = np.stack(obs)
        assert np.isfinite(obs).all()
        assert v[protocol.CORE_DIST] > 300.0  # metres raced in 40 s of simulated time
        assert 35.0 < v[21] < 70.0  # settled near the 50 km/h target (km/h)
        assert sum(rewards) > 0.0
        assert obs[:, 28].max() > 0.3  # rpm/10000 rose above idle
        assert cli.end_episode(wait_s=10)
        proc.proc.wait(10)
        assert proc.returncode() == 0
    finally:
        proc.close()


SCALE = np.asarray(
    sobs.build_obs(1.0, np.ones(19), 1.0, 1.0, 1.0, 1.0, np.ones(4), 1.0), dtype=np.float64
)
