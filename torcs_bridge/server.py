"""SCR races back to back on one UDP port, as the SCR server restarts its race.

    python -m torcs_bridge.server --port 3101 --track aalborg

serves third-party SCR clients (snakeoil3 / gym_torcs style) in SCR timing: a client
identifies, drives, and sends meta = 1; the robot answers ``***restart***`` and lets the
port go, and the next race, started ahead and waiting for the port, binds it at once, so a
new client on the same port gets a new episode with no relaunch on its side (gym_torcs's
``reset(relaunch=False)``; its ``pkill torcs`` fallback only runs when nobody answers on the
port for several seconds). Stock TORCS 1.3.7 cannot restart a race inside one process: each
race is its own ``torcs-bin`` (about 25-50 ms of start-up, done ahead).

Lockstep mode keeps its own contract: meta = 1 ends the race with ``***shutdown***`` and the
process exits; ``torcs_bridge.pool`` starts each episode in a fresh process on its own
port.

The first client to send a valid ``ID(init ...)`` gets the race (as with the SCR server); on
a shared host keep the port on loopback (the default) or behind a firewall.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time

from torcs_bridge.launcher import (
    RaceConfig,
    TorcsProcess,
    clean_stale_scratch,
    lease_fixed_port,
    lease_port,
)

BIND_WAIT_MS = 86_400_000  # a spare waits for the port up to a day
SERVER_IDENT_MS = 86_400_000  # a race waits for its client up to a day


class ScrServer:
    """One race on ``port`` and the next one started ahead, waiting for the port.

    Args:
        race: what to race; its mode must be "scr".
        port: the UDP port (default: a free one of the launcher's range).
    """

    def __init__(self, race: RaceConfig, port: int | None = None) -> None:
        if race.mode != "scr":
            raise ValueError(f"race.mode: {race.mode!r}; ScrServer serves 'scr' (lockstep "
                             "races end with ***shutdown***, one process per episode)")
        clean_stale_scratch()
        self.race = race
        self.lease = lease_port(race.addr) if port is None else lease_fixed_port(port,
                                                                                 race.addr)
        self.port = self.lease.port
        self.launches = 0
        self.finished: list[str] = []  # each ended race's robot log tail
        self.next: TorcsProcess | None = None
        try:
            self.current = self._launch()
            self.poll()
        except BaseException:
            self.lease.release()
            raise

    def _launch(self) -> TorcsProcess:
        self.launches += 1
        return TorcsProcess(self.race, port=self.port, bind_wait_ms=BIND_WAIT_MS)

    def _retire(self, p: TorcsProcess) -> None:
        self.finished.append(p.stderr_tail())
        p.close()

    def poll(self) -> None:
        """Promote the spare when the race has ended; keep a spare started ahead."""
        if self.next is not None and not self.next.alive():
            self._retire(self.next)
            self.next = None
        if not self.current.alive():
            self._retire(self.current)
            self.current, self.next = self.next or self._launch(), None
        if self.next is None:
            self.next = self._launch()

    def serve(self, races: int | None = None, poll_s: float = 0.005) -> None:
        """Poll until ``races`` races have ended (forever when None)."""
        while races is None or len(self.finished) < races:
            self.poll()
            time.sleep(poll_s)

    def close(self) -> None:
        """End both races and free the port."""
        for p in (self.current, self.next):
            if p is not None:
                p.close()
        self.lease.release()


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: serve until interrupted."""
    ap = argparse.ArgumentParser(prog="python -m torcs_bridge.server", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--port", type=int, default=3101, help="UDP port (gym_torcs: 3101)")
    ap.add_argument("--track", default="aalborg", help="installed track name")
    ap.add_argument("--step-ms", type=int, default=None,
                    help="wait for each action before reusing the last one (robot: 10)")
    args = ap.parse_args(argv)
    race = dataclasses.replace(RaceConfig(track=args.track, mode="scr"),
                               step_ms=args.step_ms, ident_ms=SERVER_IDENT_MS)
    server = ScrServer(race, port=args.port)
    print(f"serving SCR races on {race.addr}:{server.port} ({args.track}); Ctrl-C ends",
          file=sys.stderr, flush=True)
    reported = 0
    try:
        while True:
            server.poll()
            for tail in server.finished[reported:]:
                print(tail.strip(), file=sys.stderr, flush=True)
            reported = len(server.finished)
            time.sleep(0.005)
    except KeyboardInterrupt:
        return 0
    finally:
        server.close()


if __name__ == "__main__":
    sys.exit(main())
