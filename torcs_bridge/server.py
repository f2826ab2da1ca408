"""SCR races back to back on one UDP port, as the SCR server restarts its race.

    python -m torcs_bridge.server --port 3101 --track aalborg

serves third-party SCR clients (snakeoil3 / gym_torcs style) in SCR timing: a client
identifies, drives, and sends meta = 1; the robot answers ``***restart***`` and ends its
race, and the next race, started ahead and waiting on the same port, answers the next
client's init at once, so a new client on the same port gets a new episode with no
relaunch on its side (gym_torcs's ``reset(relaunch=False)``; its ``pkill torcs`` fallback
only runs when nobody answers on the port for several seconds). Stock TORCS 1.3.7 cannot
restart a race inside one process: each race is its own ``torcs-bin`` (about 25-50 ms of
start-up, done ahead). The races share the port (SO_REUSEPORT); each one's socket is
connected to its client once identified, so every other sender reaches the waiting race.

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
import threading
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
    """Races of one UDP port: one always waiting for a client, the others each driven by
    the client that identified with it (they share the port with SO_REUSEPORT; each race's
    socket is connected to its client, so a new client's init reaches the waiting race at
    once, even before the previous race has ended).

    A background thread keeps it so (``poll`` every ``poll_s``) until ``close``.

    Args:
        race: what to race; its mode must be "scr".
        port: the UDP port (default: a free one of the launcher's range).
        poll_s: how often the thread collects ended races and checks for a waiting one.
    """

    def __init__(self, race: RaceConfig, port: int | None = None, poll_s: float = 0.005
                 ) -> None:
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
        self.races: list[TorcsProcess] = []
        self.errors: list[str] = []  # poll failures of the thread (it retries)
        self.poll_s = poll_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        try:
            self.poll()
            self.races[0].wait_listening()  # the first client's init is answered at once
        except BaseException:
            self.lease.release()
            raise
        self._thread = threading.Thread(target=self._run, name=f"ScrServer:{self.port}",
                                        daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.poll_s):
            try:
                self.poll()
            except Exception as e:  # noqa: BLE001 - a failed launch: report, retry later
                self.errors.append(f"{type(e).__name__}: {e}")
                self._stop.wait(1.0)

    def _launch(self) -> TorcsProcess:
        self.launches += 1
        return TorcsProcess(self.race, port=self.port, bind_wait_ms=BIND_WAIT_MS,
                            share_port=True)

    def poll(self) -> None:
        """Collect the races that ended; keep one started and waiting for a client."""
        with self._lock:
            if self._stop.is_set():
                return
            for p in [p for p in self.races if not p.alive()]:
                self.finished.append(p.stderr_tail())
                p.close()
                self.races.remove(p)
            if all(p.identified() for p in self.races):
                self.races.append(self._launch())

    def close(self) -> None:
        """Stop the thread, end every race and free the port."""
        self._stop.set()
        self._thread.join()
        with self._lock:
            for p in self.races:
                p.close()
            self.races = []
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
    reported = errors = 0
    try:
        while True:
            for line in server.finished[reported:] + server.errors[errors:]:
                print(line.strip(), file=sys.stderr, flush=True)
            reported, errors = len(server.finished), len(server.errors)
            time.sleep(0.1)
    except KeyboardInterrupt:
        return 0
    finally:
        server.close()


if __name__ == "__main__":
    sys.exit(main())
