"""Host side of the TORCS envs: N slots, one TORCS process per episode, NumPy only.

Each slot drives one car. An episode is one TORCS process (the race starts, our robot
identifies the client, meta=1 ends it). Episode rules are ``sim_track.rules``' (an
``EpisodeRules``, e.g. the "paper" or "reference" set): terminated when facing backwards
(cos(angle) < 0), without progress (speedX*cos(angle) < min_progress_kmh for
no_progress_steps steps) or, where ``offroad_ends``, off the road (|trackPos| > 1; else
TORCS's own barriers hold the car and the episode goes on); truncated at max_steps or when
TORCS ends the race by itself (the lap-time rule, the lap count).

Faults: a TORCS process that dies or stops answering mid-episode is relaunched and the
episode's actions are replayed (TORCS is deterministic in lockstep mode, and the replayed
observation is checked against the recorded one), at most ``max_retries`` times per
episode; past that, or on a mismatch, the episode is cut (truncated, ``fault``) and the
slot starts afresh. In SCR-compatible mode an episode with more than ``max_timeouts``
client timeouts is marked ``invalid`` and restarted (it must not be scored).

A spare process per slot is started ahead (``prelaunch``), so a new episode costs an
identification, not a TORCS start-up. In SCR-compatible mode the next spare is started, and
waited for until its robot listens, before the episode that launched it identifies, so that
its start-up (16-112 ms of CPU on a loaded 2-core machine) never competes with an episode's
real-time steps; and the robot waits for the episode's first action as long as for the
identification (timeouts count from the client's first answer).
"""

from __future__ import annotations

import atexit
import functools
import struct
import weakref
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sim_track import obs as sobs
from sim_track import rules as srules
from sim_track.rules import EpisodeRules
from torcs_bridge import client, paths, protocol, scripted
from torcs_bridge.client import EpisodeOver, ScrClient, TorcsDied, TorcsTimeout
from torcs_bridge.launcher import RaceConfig, Reaper, TorcsError, TorcsProcess, clean_stale_scratch

DIST = protocol.CORE_DIST
TIMEOUTS = protocol.CORE_TIMEOUTS
CORE_LEN = protocol.CORE_LEN
# step_packed's row per car: the raw core values of the next message (the next episode's
# first where the car finished), those of the step's own message (terminal), then FLAGS
FLAGS = ("terminated", "truncated", "t", "no_progress_count", "distance", "off_track",
         "backwards", "no_progress", "fault", "invalid")
BOOL_FLAGS = frozenset({"terminated", "truncated", "off_track", "backwards", "no_progress",
                        "fault", "invalid"})
PACKED_WIDTH = 2 * CORE_LEN + len(FLAGS)
_ROW = struct.Struct(f"={PACKED_WIDTH}f")  # one row, packed straight into the f32 output
_T_COL = 2 * CORE_LEN + FLAGS.index("t")
_INVALID_COL = 2 * CORE_LEN + FLAGS.index("invalid")
_NP_COL = 2 * CORE_LEN + FLAGS.index("no_progress_count")
# torcs_bridge.native.STATUS (not imported here: the pool works without the native library)
_check = srules.check_float  # the episode rules on one car's floats (libm's cos, as C++)
_NATIVE = {"ok": 0, "done": 1, "pending": 2, "over": 3, "undecoded": 4, "not_ready": 5}


DEFAULT_MAX_TIMEOUTS = 20
LISTEN_TIMEOUT_S = 10.0


@dataclass
class PoolStats:
    """Counters of everything the pool did (recorded in the run's results)."""

    episodes: int = 0
    launches: int = 0
    spare_hits: int = 0
    faults_detected: int = 0
    retries: int = 0
    replayed_steps: int = 0
    replay_mismatches: int = 0
    episodes_cut: int = 0
    invalid_episodes: int = 0

    def as_dict(self) -> dict[str, int]:
        """Plain dict (for JSON)."""
        return dict(self.__dict__)


@dataclass
class Slot:
    """One car: its current TORCS process and client, episode counters, action history."""

    proc: TorcsProcess | None = None
    cli: ScrClient | None = None
    spare: TorcsProcess | None = None
    core: list[float] = field(default_factory=list)
    history: list[bytes] = field(default_factory=list)
    t: int = 0
    no_progress: int = 0
    gear: int = 1  # the gear last requested (the gearbox's hysteresis needs it)
    retries: int = 0


class TorcsPool:
    """N TORCS cars stepped together (host side of TorcsBatchEnv and TorcsEnv).

    Args:
        n: number of cars.
        race: RaceConfig template (its track is replaced per reset).
        angles_deg: rangefinder angles in the project's convention (deg, + left, as
            sim_track); sent to the robot negated, since SCR counts + to the right.
        prelaunch: keep one spare process per slot started ahead.
        step_timeout_s: client wait for each step's message (a hung TORCS is a fault).
        max_retries: relaunch-and-replay attempts per episode.
        max_timeouts: SCR-compatible mode: an episode with more client timeouts (steps
            whose action came too late and the last one was reused) is invalid; the default
            is what a loaded 2-core machine passes (tests/test_torcs_scr_load.py).
        gear_down_margin_kmh: the gearbox's hysteresis (``sim_track.gearbox``; 0: none, the
            gym_torcs rule).
    """

    def __init__(
        self,
        n: int,
        race: RaceConfig | None = None,
        angles_deg: tuple[float, ...] = sobs.DEFAULT_RANGEFINDER_ANGLES_DEG,
        prelaunch: bool = True,
        step_timeout_s: float = 10.0,
        ident_timeout_s: float = 30.0,
        max_retries: int = 2,
        max_timeouts: int = DEFAULT_MAX_TIMEOUTS,
        gear_down_margin_kmh: float = 0.0,
    ) -> None:
        if n < 1:
            raise ValueError(f"n: need at least one car, got {n}")
        if len(angles_deg) != sobs.N_RANGEFINDERS:
            raise ValueError(f"angles_deg: need {sobs.N_RANGEFINDERS} angles")
        self.n = n
        self.race = race or RaceConfig()
        self.scr_angles = tuple(-float(a) for a in angles_deg)
        self.prelaunch = prelaunch
        self.step_timeout_s = step_timeout_s
        self.ident_timeout_s = ident_timeout_s
        self.max_retries = max_retries
        self.max_timeouts = max_timeouts
        if not 0.0 <= gear_down_margin_kmh <= 20.0:
            raise ValueError("gear_down_margin_kmh: the gearbox's hysteresis in km/h, from 0 "
                             f"(none, gym_torcs' rule) to 20, got {gear_down_margin_kmh!r}")
        self.gear_margin = float(gear_down_margin_kmh)
        clean_stale_scratch()  # of drivers that died before they could
        self.slots = [Slot() for _ in range(n)]
        self.reaper = Reaper()
        self.stats = PoolStats()
        self.track = self.race.track
        self.rules = EpisodeRules()
        self._ready = False  # every slot has a live episode
        self._closed = False
        self.native: Any = None  # torcs_bridge.native.Bridge once use_native() was called
        self._finalizer = weakref.finalize(self, TorcsPool._kill_all, self.slots, self.reaper)
        atexit.register(self._finalizer)

    # ---- processes ----------------------------------------------------------------------
    def _launch(self) -> TorcsProcess:
        self.stats.launches += 1
        return TorcsProcess(replace(self.race, track=self.track))

    def _spare_cfg_ok(self, p: TorcsProcess | None) -> bool:
        return p is not None and p.alive() and p.cfg.track == self.track

    def _start_episode(self, i: int) -> list[float]:
        """Attach slot i to a fresh process (its spare if ready) and read the first message."""
        s = self.slots[i]
        if self._spare_cfg_ok(s.spare):
            proc, s.spare = s.spare, None
            self.stats.spare_hits += 1
        else:
            if s.spare is not None:
                s.spare.close()
                s.spare = None
            proc = self._launch()
        if self.prelaunch:
            s.spare = self._launch()
            if self.race.mode == "scr":
                s.spare.wait_listening(LISTEN_TIMEOUT_S)
        s.proc = proc
        s.cli = ScrClient(proc.port, addr=self.race.addr, alive=proc.alive,
                          timeout_s=self.step_timeout_s, why=proc.failure_report)
        s.cli.identify(self.scr_angles, timeout_s=self.ident_timeout_s)
        s.core = s.cli.recv_core()
        s.history, s.t, s.no_progress, s.gear, s.retries = [], 0, 0, 1, 0
        self.stats.episodes += 1
        self._push(i, history=True)
        return s.core

    def _end_episode(self, i: int) -> None:
        """meta=1 to the slot's process; the reaper collects it when it exits."""
        self._ready = False
        self._unready(i)
        s = self.slots[i]
        if s.cli is not None:
            s.cli.end_episode()
            s.cli.close()
            s.cli = None
        if s.proc is not None:
            if s.proc.alive():
                self.reaper.add(s.proc)
            else:
                s.proc.close()
            s.proc = None

    def _start_episodes(self, idx: list[int]) -> None:
        # launch every missing process first, so their start-ups overlap
        for i in idx:
            s = self.slots[i]
            if not self._spare_cfg_ok(s.spare):
                if s.spare is not None:
                    s.spare.close()
                s.spare = self._launch()
        for i in idx:
            for attempt in range(self.max_retries + 1):
                try:
                    self._start_episode(i)
                    break
                except (TorcsDied, TorcsTimeout, TorcsError, protocol.ProtocolError,
                        EpisodeOver) as err:
                    self.stats.faults_detected += 1
                    self._discard(i)
                    if attempt == self.max_retries:
                        raise TorcsError(f"slot {i}: cannot start an episode: {err}") from err
        self._ready = all(s.cli is not None for s in self.slots)

    def _discard(self, i: int) -> None:
        self._unready(i)
        s = self.slots[i]
        if s.cli is not None:
            s.cli.close()
            s.cli = None
        if s.proc is not None:
            s.proc.close()
            s.proc = None

    # ---- faults ----------------------------------------------------------------------------
    def _recover(self, i: int) -> list[float] | None:
        """Relaunch slot i and replay its episode; the current message, or None (cut).

        On None the slot keeps its last good message (the terminal observation).
        """
        s = self.slots[i]
        history, expected = list(s.history), list(s.core)
        t, no_progress, gear = s.t, s.no_progress, s.gear
        while s.retries < self.max_retries:
            s.retries += 1
            self.stats.retries += 1
            retries = s.retries
            self._discard(i)
            try:
                self._start_episode(i)
                self.stats.episodes -= 1  # same episode, retried
                core = s.core
                for k, act in enumerate(history):
                    if k == len(history) - 1 and core != expected:
                        self.stats.replay_mismatches += 1
                        break
                    s.cli.send(act)
                    core = s.cli.recv_core()
                    self.stats.replayed_steps += 1
                else:
                    s.history, s.core, s.t, s.no_progress = history, core, t, no_progress
                    s.gear, s.retries = gear, retries
                    self._push(i, history=True)
                    return core
                s.retries = self.max_retries  # diverged: retrying would diverge again
            except (TorcsDied, TorcsTimeout, TorcsError, protocol.ProtocolError, EpisodeOver):
                self.stats.faults_detected += 1
            s.retries = max(s.retries, retries)  # _start_episode zeroes it
        s.core, s.t, s.no_progress, s.gear = expected, t, no_progress, gear
        return None

    # ---- the env API -----------------------------------------------------------------------
    def reset(self, track: str, rules: EpisodeRules | str) -> np.ndarray:
        """End every episode, start N new ones on ``track`` under ``rules`` (an
        EpisodeRules or a rule-set name, ``sim_track.rules``): raw core values [N, CORE_LEN].
        """
        rules = srules.rules(rules)
        if track not in paths.track_categories():
            raise ValueError(f"track: {track!r} is not installed; allowed "
                             f"{sorted(paths.track_categories())}")
        self.track, self.rules = track, rules
        self._configure_native()
        for i in range(self.n):
            self._end_episode(i)
        self._start_episodes(list(range(self.n)))
        return np.asarray([s.core for s in self.slots], dtype=np.float64)

    def step(self, actions: np.ndarray, auto_reset: bool = True) -> dict[str, np.ndarray]:
        """One step of all N cars; returns the arrays of the env API (unpack of step_packed).

        With auto_reset a finished car starts its next episode at once (out["obs"] is its
        first observation); without, it stays ended until the next reset().
        """
        return unpack(self.step_packed(actions, auto_reset))

    def step_packed(self, actions: np.ndarray, auto_reset: bool = True) -> np.ndarray:
        """One step of all N cars: f32 [N, PACKED_WIDTH] rows (next core, core, FLAGS).

        ``unpack`` turns them into the env API's arrays (observations, reward). Per-car work
        is plain Python on floats (N is small; NumPy's per-call cost would dominate); faults
        are handled only where a receive fails.
        """
        if not self._ready:
            raise RuntimeError("TorcsPool.step before reset (or after a failed one)")
        if self.reaper.pending:
            self.reaper.reap()
        slots = self.slots
        (lo_s, lo_a, lo_b), (hi_s, hi_a, hi_b) = _ACTION_LOW, _ACTION_HIGH
        acts = np.asarray(actions).reshape(self.n, 3).tolist()
        margin = self.gear_margin
        for s, (steer, accel, brake) in zip(slots, acts, strict=True):
            s.gear = scripted.gear_for(s.core[21], s.gear, margin)
            # sim_track.obs.clip_action's bounds, on floats
            act = protocol.encode_action(min(max(steer, lo_s), hi_s),
                                         min(max(accel, lo_a), hi_a),
                                         min(max(brake, lo_b), hi_b), s.gear)
            s.history.append(act)
            s.cli.send(act)
        out, done = np.empty((self.n, PACKED_WIDTH), np.float32), []
        for i, s in enumerate(slots):
            prev = s.core[DIST]
            cut, fault = self._receive(i, s.cli.recv_core)
            if self._row(i, prev, cut, fault, out):
                done.append(i)
        if done:
            self._finish(done, out, auto_reset)
        return out

    def _receive(self, i: int, recv: Any) -> tuple[bool, bool]:
        """Car i's next message into its slot via ``recv()``: (cut, fault).

        A fault (the process died or hung, a malformed message) relaunches and replays the
        episode (``_recover``); if that fails the episode is cut and keeps its last message.
        """
        s = self.slots[i]
        try:
            s.core = recv()
        except EpisodeOver:
            return True, False  # TORCS ended the race itself: keep the last message
        except (TorcsDied, TorcsTimeout, protocol.ProtocolError):
            self.stats.faults_detected += 1
            if self._recover(i) is None:
                self.stats.episodes_cut += 1
                return True, True
        return False, False

    def _row(self, i: int, prev_dist: float, cut: bool, fault: bool, out: np.ndarray) -> bool:
        """Car i's counters, episode rules and packed row after a step; True if it ended."""
        s, r = self.slots[i], self.rules
        c = s.core
        term, off, back, stuck, s.no_progress = _check(c[20], c[0], c[21], s.no_progress, r)
        s.t += 1
        invalid = c[TIMEOUTS] > self.max_timeouts
        trunc = (s.t >= r.max_steps or cut or invalid) and not term
        _ROW.pack_into(out, i * _ROW.size, *c, *c, term, trunc, s.t, s.no_progress,
                       c[DIST] - prev_dist, off, back, stuck, fault, invalid)
        if term or trunc:
            self.stats.invalid_episodes += invalid
            return True
        return False

    # ---- the native step (torcs_bridge.native) ---------------------------------------------
    def use_native(self) -> None:
        """Keep the slots on the C++ side too, for TorcsBatchEnv's native step."""
        if self.native is None:
            from torcs_bridge import native

            self.native = native.Bridge(self.n)
            self._configure_native()
            for i in range(self.n):
                self._push(i, history=True)

    def _configure_native(self) -> None:
        if self.native is not None:
            r = self.rules
            self.native.configure(
                (r.max_steps, r.min_progress_kmh, r.no_progress_steps, self.max_timeouts,
                 r.offroad_ends),
                _ACTION_LOW, _ACTION_HIGH, protocol.GEAR_UP_KMH, self.gear_margin, client.POLL_S,
                self.native_config(self.track, r))

    @staticmethod
    def native_config(track: str, rules: EpisodeRules) -> int:
        """The id a native step for (track, rules) must carry (native.config_id)."""
        from torcs_bridge import native

        return native.config_id(track, rules)

    def _push(self, i: int, history: bool = False) -> None:
        """Slot i's state to the C++ side (no live episode: socket -1)."""
        if self.native is not None:
            s = self.slots[i]
            fd = s.cli.fileno() if self._live(i) else -1
            self.native.set_slot(i, fd, s.core if s.core else None, s.t, s.no_progress, s.gear)
            if history:
                self.native.set_history(i, s.history)

    def _live(self, i: int) -> bool:
        return self.slots[i].cli is not None and self.slots[i].proc is not None

    def _unready(self, i: int) -> None:
        if self.native is not None:
            s = self.slots[i]
            self.native.set_slot(i, -1, None, s.t, s.no_progress, s.gear)

    def _pull(self, i: int, history: bool = False) -> None:
        """Slot i's state as the native steps left it."""
        s = self.slots[i]
        s.core, s.t, s.no_progress, s.gear = self.native.get_slot(i)
        if history:
            s.history = self.native.history(i)

    def finish_native(self, packed: np.ndarray, status: np.ndarray,
                      actions: np.ndarray) -> np.ndarray:
        """Complete a native step for the cars its status leaves to Python; the final rows.

        "done": end the episode (and start the next); "pending": keep waiting, with the
        client's deadline and liveness checks; "over": the race ended (cut); "undecoded":
        ``protocol.decode_core`` decides (a ProtocolError is a fault); "not_ready" (all
        cars): the native step sent nothing and this Python step does all of it.
        """
        codes = np.asarray(status).tolist()
        if codes and codes[0] == _NATIVE["not_ready"]:
            for i in range(self.n):
                self._pull(i, history=True)
            out = self.step_packed(actions)
            for i in range(self.n):
                self._push(i, history=True)
            return out
        if self.reaper.pending:
            self.reaper.reap()
        out, done = np.array(packed, dtype=np.float32), []
        for i, code in enumerate(codes):
            if code == _NATIVE["ok"]:
                continue
            self._pull(i, history=code != _NATIVE["done"])
            if code == _NATIVE["done"]:
                self.stats.invalid_episodes += bool(out[i, _INVALID_COL] > 0.5)
                done.append(i)
                continue
            recv = {_NATIVE["pending"]: self.slots[i].cli.recv_core,
                    _NATIVE["over"]: _episode_over,
                    _NATIVE["undecoded"]: functools.partial(protocol.decode_core,
                                                            self.native.raw(i))}[code]
            prev = self.slots[i].core[DIST]
            cut, fault = self._receive(i, recv)
            if self._row(i, prev, cut, fault, out):
                done.append(i)
            else:
                self._push(i, history=True)
        if done:
            self._finish(done, out, auto_reset=True)
        return out

    def _finish(self, done: list[int], out: np.ndarray, auto_reset: bool) -> None:
        """End the finished cars' episodes; with auto_reset start the next ones into out."""
        for i in done:
            self._end_episode(i)
        if auto_reset:
            self._start_episodes(done)
            for i in done:
                out[i, :CORE_LEN] = self.slots[i].core
                out[i, _T_COL] = out[i, _NP_COL] = 0

    # ---- lifetime --------------------------------------------------------------------------
    def kill_slot(self, i: int) -> int:
        """Kill slot i's TORCS process group (fault injection for tests); returns its pid."""
        p = self.slots[i].proc
        if p is None:
            raise RuntimeError(f"slot {i} has no process")
        p.kill()
        return p.proc.pid

    def close(self) -> None:
        """End all processes (own process groups only) and free ports and scratch dirs."""
        if not self._closed:
            self._closed, self._ready = True, False
            self._finalizer()
            if self.native is not None:
                self.native.close()

    @staticmethod
    def _kill_all(slots: list[Slot], reaper: Reaper) -> None:
        for s in slots:
            if s.cli is not None:
                s.cli.close()
                s.cli = None
            for p in (s.proc, s.spare):
                if p is not None:
                    p.close()
            s.proc = s.spare = None
        reaper.close_all()


def _obs_scale() -> np.ndarray:
    """sim_track.obs.build_obs is a per-value scaling: its factors, taken from it once."""
    ones = np.ones((1, protocol.CORE_LEN))
    return np.asarray(_build(ones), dtype=np.float64)[0]


def _build(core: np.ndarray) -> np.ndarray:
    return sobs.build_obs(core[:, 0], core[:, 1:20], core[:, 20], core[:, 21], core[:, 22],
                          core[:, 23], core[:, 24:28], core[:, 28], xp=np)


OBS_SCALE = _obs_scale()
OBS_SCALE_F32 = OBS_SCALE.astype(np.float32)
_ACTION_LOW = sobs.ACTION_LOW.astype(float).tolist()
_ACTION_HIGH = sobs.ACTION_HIGH.astype(float).tolist()


def raw_obs(core: Any, xp: Any = np) -> Any:
    """The 29-value observations (sim_track.obs.build_obs) of core rows [N, >= 29], f32.

    Computed in f32 as core[:, :29] * OBS_SCALE, so NumPy and jax.numpy agree bit for bit;
    tests check it equals build_obs.
    """
    return xp.asarray(core[:, : sobs.OBS_DIM], dtype=xp.float32) * OBS_SCALE_F32


def unpack(packed: Any, xp: Any = np) -> dict[str, Any]:
    """The env API's arrays from step_packed's rows (NumPy, or jax.numpy inside a program).

    obs / terminal_obs are raw_obs of the next / the step's own core values; the reward is
    sim_track's, on the step's own message (f32, as the JAX car computes it).
    """
    core, term = packed[:, :CORE_LEN], packed[:, CORE_LEN:2 * CORE_LEN]
    flags = packed[:, 2 * CORE_LEN:]
    on = flags > 0.5
    out = {k: on[:, j] if k in BOOL_FLAGS else flags[:, j] for j, k in enumerate(FLAGS)}
    out["t"] = out["t"].astype(xp.int32)
    out["no_progress_count"] = out["no_progress_count"].astype(xp.int32)
    out["obs"], out["terminal_obs"] = raw_obs(core, xp), raw_obs(term, xp)
    out["reward"] = sobs.reward(term[:, 21], term[:, 0], term[:, 20], xp=xp)
    out["distance_raced"] = term[:, DIST]
    return out


def _episode_over() -> list[float]:
    raise EpisodeOver("the race ended")
