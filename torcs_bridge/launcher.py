"""Start headless TORCS races with our robot: race file, scratch dir, port lease, process group.

Each instance gets its own scratch LOCALDIR (removed when it ends) and a UDP port held by a
lock file (``flock`` in a shared lock dir), so two runs on one host never collide. TORCS
runs as ``torcs-bin -r race.xml`` in its own process group (session); only that group is
ever signalled, never a process found by name.

Children die with their launcher: each robot holds the read end of a pipe whose write end
only the launching process has (``WOA_SCR_PARENT_FD``); when that process ends, even by
SIGKILL, the pipe closes and the robot exits (status 6) at its next wait. Each scratch dir
names its owner (pid and start time); ``clean_stale_scratch`` removes those of dead owners,
once per process at the first launch and at every pool or server start.
"""

from __future__ import annotations

import fcntl
import ipaddress
import os
import random
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from torcs_bridge import paths

SCRATCH_PREFIX = "woa-torcs-"
OWNER_FILE = "owner"  # "<pid> <start time>" of the launching process
TORCS_FILE = "torcs.pid"  # the same for the torcs-bin process
PORT_RANGE = (23000, 27000)
EXIT_REASONS = {
    3: "lockstep deadline: the client sent no action in time",
    4: "identification deadline: no client identified in time",
    5: "robot socket/option error",
    6: "the launching process ended",
}


class TorcsError(RuntimeError):
    """TORCS could not be started or ended unexpectedly."""


@dataclass(frozen=True)
class RaceConfig:
    """What one TORCS instance races: track, laps, factors and the robot's timing mode."""

    track: str = "aalborg"
    laps: int = 100
    fuel_factor: float = 0.0
    damage_factor: float = 0.0
    mode: str = "lockstep"  # or "scr"
    step_ms: int | None = None  # robot default: 60000 (lockstep) or 10 (scr)
    ident_ms: int = 30000
    addr: str = "127.0.0.1"
    # a non-loopback addr serves other hosts too: the first sender of a valid init gets
    # the race (as with the SCR server), so it must be asked for explicitly
    allow_remote: bool = False

    def __post_init__(self) -> None:
        tracks = paths.track_categories()
        if tracks and self.track not in tracks:
            raise ValueError(f"track: {self.track!r} is not installed; allowed {sorted(tracks)}")
        if self.mode not in ("lockstep", "scr"):
            raise ValueError(f"mode: {self.mode!r}; allowed 'lockstep', 'scr'")
        try:
            ip = ipaddress.IPv4Address(self.addr)
        except ValueError:
            raise ValueError(f"addr: {self.addr!r} is not an IPv4 address (e.g. 127.0.0.1)"
                             ) from None
        if not ip.is_loopback and not self.allow_remote:
            raise ValueError(f"addr: {self.addr} is not a loopback address; any host that "
                             "reaches it could take the race (the first valid init gets it): "
                             "pass allow_remote=True to serve it anyway")
        if self.laps < 1:
            raise ValueError(f"laps: must be >= 1, got {self.laps}")
        for name in ("fuel_factor", "damage_factor"):
            v = getattr(self, name)
            if not 0.0 <= v <= 5.0:
                raise ValueError(f"{name}: must lie in [0, 5], got {v}")


def race_xml(cfg: RaceConfig) -> str:
    """The practice race file for one car of our robot on cfg.track."""
    category = paths.track_categories().get(cfg.track, "road")
    return f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="woa-practice" type="param" mode="mw">
  <section name="Header">
    <attstr name="name" val="woa practice"/>
    <attnum name="priority" val="100"/>
  </section>
  <section name="Tracks">
    <attnum name="maximum number" val="1"/>
    <section name="1">
      <attstr name="name" val="{cfg.track}"/>
      <attstr name="category" val="{category}"/>
    </section>
  </section>
  <section name="Races">
    <section name="1"><attstr name="name" val="Practice"/></section>
  </section>
  <section name="Practice">
    <attnum name="laps" val="{cfg.laps}"/>
    <attstr name="type" val="practice"/>
    <attstr name="starting order" val="drivers list"/>
    <attstr name="restart" val="no"/>
    <attstr name="display mode" val="results only"/>
    <attstr name="display results" val="no"/>
    <attnum name="fuel consumption factor" val="{cfg.fuel_factor}"/>
    <attnum name="damage factor" val="{cfg.damage_factor}"/>
    <section name="Starting Grid">
      <attnum name="rows" val="1"/>
      <attnum name="distance to start" val="0"/>
      <attnum name="distance between columns" val="20"/>
      <attnum name="offset within a column" val="0"/>
      <attnum name="initial speed" unit="km/h" val="0"/>
      <attnum name="initial height" unit="m" val="0.2"/>
    </section>
  </section>
  <section name="Drivers">
    <attnum name="maximum number" val="1"/>
    <attstr name="focused module" val="{paths.ROBOT_NAME}"/>
    <attnum name="focused idx" val="0"/>
    <section name="1">
      <attnum name="idx" val="0"/>
      <attstr name="module" val="{paths.ROBOT_NAME}"/>
    </section>
  </section>
</params>
"""


ROBOT_XML = f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="{paths.ROBOT_NAME}" type="robotdef">
  <section name="Robots">
    <section name="index">
      <section name="0">
        <attstr name="name" val="{paths.ROBOT_NAME}"/>
        <attstr name="desc" val="SCR server for woa-jax"/>
        <attstr name="team" val="woa-jax"/>
        <attstr name="author" val="woa-jax"/>
        <attstr name="car name" val="car1-trb1"/>
        <attnum name="race number" val="1"/>
      </section>
    </section>
  </section>
</params>
"""

RACEENGINE_XML = """<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd">
<params name="" type="template" mode="mw">
  <section name="Modules">
    <attstr name="track" val="track"/>
    <attstr name="simu" val="simuv2"/>
  </section>
</params>
"""


def lock_dir() -> Path:
    """The shared dir of port lock files (``paths.lock_dir_path``), created if missing."""
    d = paths.lock_dir_path()
    d.mkdir(parents=True, exist_ok=True)
    return d


@dataclass
class PortLease:
    """A UDP port reserved by an exclusive flock on lock_dir()/port-N.lock."""

    port: int
    _fd: int = field(repr=False, default=-1)

    def release(self) -> None:
        """Drop the lock (the lock file stays, harmless)."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def _udp_free(addr: str, port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((addr, port))
        return True
    except OSError:
        return False
    finally:
        s.close()


def _lock_port(port: int) -> int | None:
    """The fd of an exclusive lock on port's lock file, or None when another run holds it."""
    fd = os.open(lock_dir() / f"port-{port}.lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def lease_fixed_port(port: int, addr: str = "127.0.0.1") -> PortLease:
    """Reserve the given UDP port; TorcsError naming who holds it when it is not free."""
    if not 1 <= port <= 65535:
        raise ValueError(f"port: must lie in 1..65535, got {port}")
    fd = _lock_port(port)
    if fd is None:
        raise TorcsError(f"UDP port {port} is leased by another woa-jax run "
                         f"(lock file {lock_dir() / f'port-{port}.lock'})")
    if not _udp_free(addr, port):
        os.close(fd)
        raise TorcsError(f"UDP port {addr}:{port} is taken by another program")
    return PortLease(port, fd)


def lease_port(addr: str = "127.0.0.1", tries: int = 200) -> PortLease:
    """Reserve a free UDP port in PORT_RANGE (lock file held until release)."""
    rng = random.Random()
    for _ in range(tries):
        port = rng.randrange(*PORT_RANGE)
        fd = _lock_port(port)
        if fd is None:
            continue
        if _udp_free(addr, port):
            return PortLease(port, fd)
        os.close(fd)
    raise TorcsError(f"no free UDP port in {PORT_RANGE} after {tries} tries")


def _start_time(pid: int) -> str | None:
    """The start time (clock ticks since boot) of a running, non-zombie process, else None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = stat[stat.rindex(")") + 2:].split()
    return None if fields[0] in ("Z", "X") else fields[19]


def process_tag(pid: int) -> str:
    """"<pid> <start time>": names one process even after its pid is reused."""
    return f"{pid} {_start_time(pid)}"


def tag_alive(tag: str) -> bool:
    """True while the process a process_tag names still runs."""
    pid, _, start = tag.partition(" ")
    return pid.isdigit() and _start_time(int(pid)) == start


def _scratch_in_use(d: Path) -> bool:
    for name in (OWNER_FILE, TORCS_FILE):
        try:
            if tag_alive((d / name).read_text().strip()):
                return True
        except OSError:
            continue
    return False


def clean_stale_scratch(root: Path | None = None) -> list[Path]:
    """Remove the scratch dirs whose owner and TORCS process are both gone; returns them.

    Dirs without an owner file (made before owners were recorded) are left alone.
    """
    removed = []
    for d in Path(root or tempfile.gettempdir()).glob(f"{SCRATCH_PREFIX}*"):
        if (d / OWNER_FILE).exists() and not _scratch_in_use(d):
            shutil.rmtree(d, ignore_errors=True)
            removed.append(d)
    return removed


_cleaned_once = False


def _clean_once() -> None:
    global _cleaned_once
    if not _cleaned_once:
        _cleaned_once = True
        clean_stale_scratch()


class TorcsProcess:
    """One headless TORCS race with our robot, in its own process group and scratch dir.

    Args:
        cfg: what to race.
        libdir: the LIBDIR with our robot (default: the installed one).
        port: race on this port, leased by the caller (default: lease a free one).
        bind_wait_ms: how long the robot retries binding a port in use (a spare started
            ahead on the port of a running race).
        share_port: bind with SO_REUSEPORT and connect to the client once identified, so
            that several races of one server share the port (torcs_bridge.server).
    """

    def __init__(self, cfg: RaceConfig, libdir: Path | None = None, port: int | None = None,
                 bind_wait_ms: int = 0, share_port: bool = False) -> None:
        if not paths.TORCS_BIN.exists():
            raise TorcsError(f"{paths.TORCS_BIN} not found: run python -m torcs_bridge.install")
        self.cfg = cfg
        self.libdir = libdir or paths.private_libdir()
        robot = self.libdir / "drivers" / paths.ROBOT_NAME / f"{paths.ROBOT_NAME}.so"
        if not robot.exists():
            raise TorcsError(f"{robot} not found: run python -m torcs_bridge.install")
        self.lease = lease_port(cfg.addr) if port is None else None
        self.port = self.lease.port if self.lease is not None else port
        self.bind_wait_ms = bind_wait_ms
        self.share_port = share_port
        self._identified = False
        _clean_once()
        self.scratch = Path(tempfile.mkdtemp(prefix=SCRATCH_PREFIX))
        self._write_files()
        self.started_at = time.monotonic()
        self.ended_at: float | None = None
        watch_r, self._watchdog = os.pipe()  # the robot exits when our end closes
        try:
            with open(self.scratch / "stderr.log", "wb") as err, \
                    open(self.scratch / "stdout.log", "wb") as out:
                self.proc = subprocess.Popen(
                    self._argv(),
                    cwd=paths.DATADIR,
                    env=self._env(watch_r),
                    stdin=subprocess.DEVNULL,
                    stdout=out,
                    stderr=err,
                    start_new_session=True,
                    pass_fds=(watch_r,),
                )
        except BaseException:
            os.close(self._watchdog)
            shutil.rmtree(self.scratch, ignore_errors=True)
            if self.lease is not None:
                self.lease.release()
            raise
        finally:
            os.close(watch_r)
        (self.scratch / TORCS_FILE).write_text(process_tag(self.proc.pid))

    def _write_files(self) -> None:
        local = self.scratch / "local"
        (local / "config").mkdir(parents=True)
        (local / "drivers" / paths.ROBOT_NAME).mkdir(parents=True)
        (local / "config" / "raceengine.xml").write_text(RACEENGINE_XML)
        (local / "drivers" / paths.ROBOT_NAME / f"{paths.ROBOT_NAME}.xml").write_text(ROBOT_XML)
        (self.scratch / "race.xml").write_text(race_xml(self.cfg))
        (self.scratch / OWNER_FILE).write_text(process_tag(os.getpid()))

    def _argv(self) -> list[str]:
        return [
            str(paths.TORCS_BIN),
            "-l", f"{self.scratch / 'local'}/",
            "-L", f"{self.libdir}/",
            "-D", f"{paths.DATADIR}/",
            "-r", str(self.scratch / "race.xml"),
        ]

    def _env(self, watchdog_fd: int) -> dict[str, str]:
        env = paths.child_env()
        env["LD_LIBRARY_PATH"] = f"{self.libdir / 'lib'}"
        env["WOA_SCR_ADDR"] = self.cfg.addr
        env["WOA_SCR_PORT"] = str(self.port)
        env["WOA_SCR_MODE"] = self.cfg.mode
        env["WOA_SCR_IDENT_MS"] = str(self.cfg.ident_ms)
        if self.cfg.step_ms is not None:
            env["WOA_SCR_STEP_MS"] = str(self.cfg.step_ms)
        env["WOA_SCR_PARENT_FD"] = str(watchdog_fd)
        if self.share_port:
            env["WOA_SCR_REUSEPORT"] = "1"
        if self.bind_wait_ms:
            env["WOA_SCR_BIND_WAIT_MS"] = str(self.bind_wait_ms)
        return env

    def alive(self) -> bool:
        """True while the TORCS process runs."""
        return self.proc.poll() is None

    def listening(self) -> bool:
        """True once the robot has bound its port (its "listening" line is in the log)."""
        return b"woa_scr: listening on" in self._stderr_head()

    def wait_listening(self, timeout_s: float = 10.0) -> bool:
        """Wait until the robot listens (its start-up done), it ended, or timeout_s passed;
        True when it listens."""
        deadline = time.monotonic() + timeout_s
        while self.alive() and not self.listening() and time.monotonic() < deadline:
            time.sleep(0.002)
        return self.listening()

    def identified(self) -> bool:
        """True once a client has identified (the robot's "identified" line is in the log)."""
        if not self._identified:
            self._identified = b"woa_scr: identified" in self._stderr_head()
        return self._identified

    def _stderr_head(self, n: int = 4096) -> bytes:
        try:
            with open(self.scratch / "stderr.log", "rb") as f:
                return f.read(n)
        except OSError:
            return b""

    def returncode(self) -> int | None:
        """Exit status once ended (negative: killed by that signal)."""
        return self.proc.poll()

    def _tail(self, name: str, n: int) -> str:
        try:
            return (self.scratch / name).read_bytes()[-n:].decode(errors="replace")
        except OSError:
            return ""

    def stderr_tail(self, n: int = 2000) -> str:
        """The end of TORCS' stderr (robot messages), for error reports."""
        return self._tail("stderr.log", n)

    def stdout_tail(self, n: int = 2000) -> str:
        """The end of TORCS' stdout (where TORCS says why a robot did not load)."""
        return self._tail("stdout.log", n)

    def describe_exit(self) -> str:
        """A human-readable reason for the exit status."""
        rc = self.returncode()
        if rc is None:
            return "running"
        if rc < 0:
            return f"killed by signal {-rc}"
        if rc == 5 and "woa_scr: bind" in self.stderr_tail():
            return f"UDP port {self.cfg.addr}:{self.port} is taken by another program"
        if "No driver for that race" in self.stdout_tail():
            return (f"TORCS could not load the robot {self.libdir / 'drivers' / paths.ROBOT_NAME}"
                    " (see its stdout): run python -m torcs_bridge.install")
        return EXIT_REASONS.get(rc, f"exit status {rc}")

    def failure_report(self) -> str:
        """Why the instance ended, with the tails of the robot's stderr and TORCS's stdout."""
        lines = [f"TORCS process on port {self.port} ended: {self.describe_exit()}"]
        for name, tail in (("stderr", self.stderr_tail(1500)), ("stdout", self.stdout_tail(1500))):
            if tail.strip():
                lines.append(f"--- TORCS {name} (end) ---\n{tail.strip()}")
        return "\n".join(lines)

    def kill(self) -> None:
        """SIGKILL this instance's own process group (only if it is still ours and alive)."""
        if self.proc.poll() is None:
            try:
                os.killpg(self.proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass

    def close(self, grace_s: float = 0.0) -> None:
        """Wait up to grace_s for a normal exit, else kill; remove scratch, free the port."""
        if self.proc.poll() is None and grace_s > 0:
            try:
                self.proc.wait(timeout=grace_s)
            except subprocess.TimeoutExpired:
                pass
        self.kill()
        self.proc.wait()
        if self._watchdog >= 0:
            os.close(self._watchdog)
            self._watchdog = -1
        shutil.rmtree(self.scratch, ignore_errors=True)
        if self.lease is not None:
            self.lease.release()


class Reaper:
    """Instances that were asked to end (meta=1); collected without blocking the caller."""

    def __init__(self, grace_s: float = 5.0) -> None:
        self.grace_s = grace_s
        self._pending: list[TorcsProcess] = []

    @property
    def pending(self) -> int:
        """Instances not collected yet."""
        return len(self._pending)

    def add(self, p: TorcsProcess) -> None:
        """Hand over an instance that will exit by itself soon."""
        p.ended_at = time.monotonic()
        self._pending.append(p)
        self.reap()

    def reap(self) -> None:
        """Close instances that exited, kill those past their grace time."""
        now = time.monotonic()
        keep = []
        for p in self._pending:
            if not p.alive() or now - p.ended_at > self.grace_s:
                p.close()
            else:
                keep.append(p)
        self._pending = keep

    def close_all(self) -> None:
        """Kill and close everything still pending."""
        for p in self._pending:
            p.close()
        self._pending = []
