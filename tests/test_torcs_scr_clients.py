"""Real TORCS in SCR timing with a client that talks as gym_torcs's snakeoil3 does: a long
episode with no rejected action, then a gym_torcs-style reset (meta = 1, a new client on the
same port) that gets a second episode from torcs_bridge.server."""

from __future__ import annotations

import dataclasses

from tests.snakeoil_style import SnakeoilStyleClient, action_message, drive_action
from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge.launcher import RaceConfig
from torcs_bridge.server import SERVER_IDENT_MS, ScrServer

pytestmark = torcs_marks(240)

STEPS = 2000


def _drive(cli: SnakeoilStyleClient, s: dict | str, steps: int) -> dict[str, list[float]]:
    """Answer ``steps`` messages from ``s`` on; the last message."""
    for _ in range(steps):
        assert isinstance(s, dict), f"the race ended early: {s}"
        cli.send(drive_action(s))
        s = cli.receive()
    return s


def test_snakeoil_style_client_drives_and_resets_on_the_same_port():
    race = dataclasses.replace(RaceConfig(track="aalborg", mode="scr"),
                               ident_ms=SERVER_IDENT_MS)
    server = ScrServer(race)
    try:
        first = SnakeoilStyleClient(server.port)
        first.identify()
        s = _drive(first, first.receive(), STEPS)
        print(f"\nsnakeoil-style client: {STEPS} steps, distRaced {s['distRaced'][0]:.0f} m, "
              f"scrIgnored {s['scrIgnored'][0]:.0f}, scrTimeouts {s['scrTimeouts'][0]:.0f}")
        assert s["scrIgnored"][0] == 0  # every action was used
        assert s["distRaced"][0] > 500.0 and abs(s["trackPos"][0]) < 1.0
        first.send(action_message(0.0, 1.0, 0.0, 1.0, 0.0, meta=1.0))
        while isinstance(s, dict):
            s = first.receive()
        assert s == "***restart***"
        # gym_torcs's reset: a new client (a new socket) on the same port
        second = SnakeoilStyleClient(server.port)
        second.identify(timeout_s=10)
        assert first.tries == second.tries == 1  # a waiting race answered the first init
        s2 = second.receive()
        assert isinstance(s2, dict) and s2["distRaced"][0] == 0.0
        assert s2["curLapTime"][0] < 0.1 and s2["scrIgnored"][0] == 0
        s2 = _drive(second, s2, 100)
        assert s2["distRaced"][0] > 1.0 and s2["scrIgnored"][0] == 0
        print(f"second episode: identified after {second.tries} init(s), "
              f"{s2['distRaced'][0]:.1f} m in 100 steps")
        first.close()
        second.close()
    finally:
        server.close()
