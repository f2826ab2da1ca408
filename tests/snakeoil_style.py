"""A test client that talks as gym_torcs's snakeoil3 client does (written for these tests
from its documented message formats, no code taken from it).

What it sends, byte for byte as snakeoil3 would: ``SCR(init <its 19 angles>)`` from an
unconnected UDP socket with a 1 s receive timeout, repeated until ``***identified***``; then
per step every action field in the order accel, brake, clutch, gear, steer, focus, meta,
each number as ``%.3f`` and focus as five integers (``(focus -90 -45 0 45 90)``); meta = 1
(``(meta 1.000)``) asks for a restart. A reset is a new client on the same port.
"""

from __future__ import annotations

import math
import socket
import time

from torcs_bridge.protocol import auto_gear

INIT_ANGLES = "-45 -19 -12 -7 -4 -2.5 -1.7 -1 -.5 0 .5 1 1.7 2.5 4 7 12 19 45"
FOCUS = (-90, -45, 0, 45, 90)
CONTROL = ("***identified***", "***shutdown***", "***restart***")


def action_message(accel: float, brake: float, clutch: float, gear: float, steer: float,
                   meta: float = 0.0, focus: tuple[int, ...] = FOCUS) -> bytes:
    """One action datagram in snakeoil3's format."""
    nums = {"accel": accel, "brake": brake, "clutch": clutch, "gear": gear, "steer": steer}
    body = "".join(f"({k} {v:.3f})" for k, v in nums.items())
    return f"{body}(focus {' '.join(str(f) for f in focus)})(meta {meta:.3f})".encode()


def parse_sensors(text: str) -> dict[str, list[float]]:
    """The groups of a sensor message as {name: values}."""
    out = {}
    for group in text.strip().strip("\x00").strip().lstrip("(").rstrip(")").split(")("):
        name, *values = group.split(" ")
        out[name] = [float(v) for v in values]
    return out


class SnakeoilStyleClient:
    """One episode's client: identify, then receive sensors and answer actions."""

    def __init__(self, port: int, host: str = "127.0.0.1", sid: str = "SCR") -> None:
        self.addr = (host, port)
        self.sid = sid
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.settimeout(1.0)
        self.tries = 0

    def identify(self, timeout_s: float = 30.0) -> None:
        """Send the init until ***identified*** (each try waits 1 s, as snakeoil3)."""
        deadline = time.monotonic() + timeout_s
        msg = f"{self.sid}(init {INIT_ANGLES})".encode()
        while time.monotonic() < deadline:
            self.tries += 1
            self.sock.sendto(msg, self.addr)
            try:
                data, _ = self.sock.recvfrom(2**17)
            except OSError:
                continue
            if "***identified***" in data.decode():
                return
        raise TimeoutError(f"not identified on port {self.addr[1]} within {timeout_s} s")

    def receive(self, timeout_s: float = 10.0) -> dict[str, list[float]] | str:
        """The next sensor message, or the control string that ended the race."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                data, _ = self.sock.recvfrom(2**17)
            except OSError:
                continue
            text = data.decode()
            for c in CONTROL[1:]:
                if c in text:
                    return c
            if text and CONTROL[0] not in text:
                return parse_sensors(text)
        raise TimeoutError(f"no message on port {self.addr[1]} within {timeout_s} s")

    def send(self, message: bytes) -> None:
        """One datagram to the server."""
        self.sock.sendto(message, self.addr)

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()


def drive_action(s: dict[str, list[float]]) -> bytes:
    """The tests' axis-following policy (as tests/test_torcs_env.py's axis_policy, on SCR
    units), throttle on below 70 km/h, gears by speed: the action datagram."""
    steer = max(-1.0, min(1.0, s["angle"][0] / math.pi * 10.0 - s["trackPos"][0] * 0.1))
    accel = 0.6 if s["speedX"][0] < 70.0 else 0.0
    return action_message(accel, 0.0, 0.0, float(auto_gear(s["speedX"][0])), steer)
