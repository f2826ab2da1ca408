"""The UDP client of one SCR server (our robot): identification, steps, episode end.

Waits are sliced (``POLL_S``) so that a TORCS process that dies is noticed at once
(``TorcsDied``) rather than at the end of the whole timeout (``TorcsTimeout``).
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable

from sim_track import obs as sobs
from torcs_bridge import protocol

POLL_S = 0.05


class EpisodeOver(RuntimeError):
    """The server sent ***shutdown*** or ***restart***: the race has ended."""


class TorcsTimeout(TimeoutError):
    """No answer from the server within the timeout."""


class TorcsDied(RuntimeError):
    """The TORCS process ended while the client waited for it."""


class ScrClient:
    """A connected UDP socket to one SCR server.

    Args:
        port: the server's UDP port.
        addr: the server's address.
        alive: optional callable, False once the server's process has ended.
        timeout_s: default wait for each server message.
        why: optional callable, the message of TorcsDied (e.g. TorcsProcess.failure_report:
            the exit reason and the tails of TORCS's output).
    """

    def __init__(
        self,
        port: int,
        addr: str = "127.0.0.1",
        alive: Callable[[], bool] | None = None,
        timeout_s: float = 10.0,
        why: Callable[[], str] | None = None,
    ) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((addr, 0))
        self.sock.connect((addr, port))
        self._slice = POLL_S
        self.sock.settimeout(self._slice)
        self.alive = alive or (lambda: True)
        self.why = why or (lambda: "TORCS process ended")
        self.timeout_s = timeout_s
        self.last_raw: bytes = b""

    def fileno(self) -> int:
        """The socket's file descriptor (for select over several clients)."""
        return self.sock.fileno()

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def send(self, data: bytes) -> None:
        """Send one datagram (a refused send, the server not bound yet, is ignored)."""
        try:
            self.sock.send(data)
        except (ConnectionRefusedError, BlockingIOError, TimeoutError):
            pass

    def _set_slice(self, s: float) -> None:
        if s != self._slice:
            self._slice = s
            self.sock.settimeout(s)

    def recv_raw(self, timeout_s: float | None = None) -> bytes:
        """The next datagram from the server; TorcsDied / TorcsTimeout otherwise."""
        timeout_s = self.timeout_s if timeout_s is None else timeout_s
        self._set_slice(max(min(timeout_s, POLL_S), 1e-4))
        deadline = None
        while True:
            try:
                data = self.sock.recv(65536)
                self.last_raw = data
                return data
            except TimeoutError:
                pass
            except ConnectionRefusedError:
                pass  # ICMP from a port nobody listens on (yet / any more)
            now = time.monotonic()
            if deadline is None:
                deadline = now + timeout_s - self._slice
            if not self.alive():
                raise TorcsDied(self.why())
            left = deadline - now
            if left <= 0:
                self._set_slice(POLL_S)
                raise TorcsTimeout(f"no message from the server within {timeout_s} s")
            self._set_slice(max(min(left, POLL_S), 1e-4))

    def identify(
        self,
        angles: tuple[float, ...] = sobs.DEFAULT_RANGEFINDER_ANGLES_DEG,
        timeout_s: float = 30.0,
        retry_s: float = 0.01,
    ) -> None:
        """Send ID(init ...) until ***identified*** (the server may still be starting)."""
        msg = protocol.encode_init(angles)
        deadline = time.monotonic() + timeout_s
        while True:
            self.send(msg)
            try:
                data = self.recv_raw(min(retry_s, max(deadline - time.monotonic(), 0.0)))
            except TorcsTimeout:
                if time.monotonic() >= deadline:
                    raise TorcsTimeout(f"not identified within {timeout_s} s") from None
                continue
            if data == protocol.IDENTIFIED:
                return

    def recv_sensors(self, timeout_s: float | None = None) -> dict[str, tuple[float, ...]]:
        """The next sensor message; EpisodeOver on ***shutdown*** / ***restart***."""
        data = self.recv_raw(timeout_s)
        while data == protocol.IDENTIFIED:  # a late answer to a repeated init
            data = self.recv_raw(timeout_s)
        if data in (protocol.SHUTDOWN, protocol.RESTART):
            raise EpisodeOver(data.decode())
        return protocol.decode_sensors(data)

    def recv_core(self, timeout_s: float | None = None) -> list[float]:
        """Fast path: the next sensor message as protocol.decode_core values."""
        data = self.recv_raw(timeout_s)
        while data == protocol.IDENTIFIED:
            data = self.recv_raw(timeout_s)
        if data in (protocol.SHUTDOWN, protocol.RESTART):
            raise EpisodeOver(data.decode())
        return protocol.decode_core(data)

    def drain_latest(self) -> bytes | None:
        """Read everything queued and return the newest datagram (SCR-compatible mode)."""
        latest = None
        self.sock.setblocking(False)
        try:
            while True:
                try:
                    latest = self.sock.recv(65536)
                except (BlockingIOError, ConnectionRefusedError):
                    return latest
        finally:
            self.sock.settimeout(self._slice)

    def step(
        self, steer: float, accel: float, brake: float, gear: int, clutch: float = 0.0
    ) -> dict[str, tuple[float, ...]]:
        """Send one action and return the next sensors."""
        self.send(protocol.encode_action(steer, accel, brake, gear, clutch))
        return self.recv_sensors()

    def end_episode(self, wait_s: float = 0.0) -> bool:
        """Send meta=1 (ends the race); optionally wait for ***shutdown*** (lockstep mode) or
        ***restart*** (scr mode). True if seen."""
        self.send(protocol.encode_action(0.0, 0.0, 1.0, 0, 0.0, meta=1))
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            try:
                if self.recv_raw(deadline - time.monotonic()) in (protocol.SHUTDOWN,
                                                                  protocol.RESTART):
                    return True
            except (TorcsTimeout, TorcsDied):
                return False
        return False
