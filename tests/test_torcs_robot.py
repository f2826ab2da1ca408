"""Real TORCS: the robot under >= 10,000 bad datagrams, foreign senders, both timing modes."""

from __future__ import annotations

import random
import socket
import time

import pytest

from tests.test_torcs_protocol import SNAKEOIL_ACTION, VALID_ACTIONS, fuzz_corpus, python_verdict
from tests.torcs_support import robot_installed, torcs_marks  # noqa: F401
from torcs_bridge import protocol
from torcs_bridge.client import ScrClient
from torcs_bridge.launcher import RaceConfig, TorcsProcess

pytestmark = torcs_marks(180)


def _start(**kw) -> tuple[TorcsProcess, ScrClient]:
    proc = TorcsProcess(RaceConfig(track="aalborg", **kw))
    cli = ScrClient(proc.port, alive=proc.alive, timeout_s=20)
    cli.identify(timeout_s=20)
    return proc, cli


def _batches(corpus: list[bytes]):
    """Chunks small enough for the kernel's default socket buffer (no drops)."""
    batch, size = [], 0
    for d in corpus:
        batch.append(d)
        size += len(d) + 1024
        if len(batch) == 100 or size > 120_000:
            yield batch
            batch, size = [], 0
    if batch:
        yield batch


def test_robot_ignores_and_counts_10000_bad_datagrams():
    bad = [d for d in fuzz_corpus(16_000, seed=5) if python_verdict(d) == "X"][:10_500]
    bad += [b"", b"(" * 999, b"x" * 1001, random.Random(0).randbytes(60_000)]
    assert len(bad) >= 10_000
    proc, cli = _start()
    try:
        s = cli.recv_sensors()
        ignored = s["scrIgnored"][0]
        steps = 0
        for batch in _batches(bad):
            for d in batch:
                cli.send(d)
            s = cli.step(0.0, 0.2, 0.0, 1)  # the next valid exchange still works
            steps += 1
            assert s["scrIgnored"][0] == ignored + len(batch)
            ignored = s["scrIgnored"][0]
        assert ignored >= 10_000 and proc.alive()
        # a datagram from another socket, even a valid action, is ignored and counted
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.sendto(VALID_ACTIONS[0], ("127.0.0.1", proc.port))
        other.close()
        s = cli.step(0.0, 0.2, 0.0, 1)
        assert s["scrIgnored"][0] == ignored + 1
        assert cli.end_episode(wait_s=10)
        proc.proc.wait(10)
        assert proc.returncode() == 0
        assert f"steps={steps + 2}" in proc.stderr_tail()
    finally:
        proc.close()


def test_garbage_during_identification_is_ignored():
    proc = TorcsProcess(RaceConfig(track="aalborg"))
    try:
        cli = ScrClient(proc.port, alive=proc.alive, timeout_s=20)
        init = protocol.encode_init((0.0,) * 19)
        bad = [d for d in fuzz_corpus(2000, seed=9) if python_verdict(d) == "X"][:40]
        deadline = time.monotonic() + 20
        s = None
        while s is None and time.monotonic() < deadline:
            for d in bad:
                cli.send(d)
            cli.send(init)
            try:
                if cli.recv_raw(0.02) == protocol.IDENTIFIED:
                    s = cli.recv_sensors()
            except Exception:  # noqa: BLE001 - not bound yet: retry
                continue
        assert s is not None, "never identified"
        assert s["scrIgnored"][0] >= len(bad)  # garbage before the init was counted
        assert s["track"][9] > 100  # all 19 rays straight ahead, as asked
        assert cli.end_episode(wait_s=10)
    finally:
        proc.close()


def test_lockstep_deadline_ends_with_error_status():
    proc, cli = _start(step_ms=300)
    try:
        cli.recv_sensors()
        time.sleep(1.0)  # no action: the robot must not reuse the last one
        proc.proc.wait(10)
        assert proc.returncode() == 3
        assert "lockstep deadline" in proc.describe_exit()
        assert "no action within 300 ms" in proc.stderr_tail()
    finally:
        proc.close()


def test_identification_deadline():
    proc = TorcsProcess(RaceConfig(track="aalborg", ident_ms=300))
    try:
        proc.proc.wait(20)
        assert proc.returncode() == 4
    finally:
        proc.close()


def test_scr_mode_reuses_last_action_and_counts_timeouts():
    proc, cli = _start(mode="scr", step_ms=2)
    try:
        cli.recv_sensors()
        cli.send(protocol.encode_action(0.0, 1.0, 0.0, 1))
        time.sleep(0.3)  # the race runs on without us, with full throttle reused
        latest = cli.drain_latest()
        s = protocol.decode_sensors(latest)
        assert s["scrTimeouts"][0] > 10
        assert s["speedX"][0] > 5.0
        assert cli.end_episode(wait_s=10)
    finally:
        proc.close()


def test_bad_track_and_mode_are_clear_errors():
    with pytest.raises(ValueError, match="track"):
        RaceConfig(track="nowhere")
    with pytest.raises(ValueError, match="mode"):
        RaceConfig(mode="fast")


def test_scr_grammar_on_the_robot_counts_only_bad_values():
    """snakeoil3's action (five-value focus, %.3f numbers), tabs, a trailing newline and
    unknown groups are used; a non-finite steer is rejected and counted in scrIgnored."""
    proc, cli = _start(mode="scr", step_ms=2000)
    try:
        s = cli.recv_sensors()
        ignored = s["scrIgnored"][0]
        cli.send(SNAKEOIL_ACTION.replace(b"(accel 0.200)", b"(accel 1.000)"))
        s = cli.recv_sensors()
        for data in (b"(accel\t1)(gear 1)(steer 0)(view 3)\r\n", SNAKEOIL_ACTION + b"\n\x00"):
            for _ in range(40):
                cli.send(data)
                s = cli.recv_sensors()
        assert s["scrIgnored"][0] == ignored and s["speedX"][0] > 5.0
        cli.send(b"(accel 1)(steer nan)")
        cli.send(b"(accel 0)(gear 1)(steer 0)")
        s = cli.recv_sensors()
        assert s["scrIgnored"][0] == ignored + 1
        assert cli.end_episode(wait_s=10)  # scr mode answers ***restart***
        assert cli.last_raw == protocol.RESTART
    finally:
        proc.close()


def test_a_client_whose_every_action_is_rejected_is_warned_about():
    """From its first answer on (no wait for a valid first action that never comes)."""
    proc, cli = _start(mode="scr", step_ms=1)
    try:
        cli.recv_sensors()
        deadline = time.monotonic() + 10  # the robot's first-action wait is 30 s
        while "warning" not in proc.stderr_tail() and time.monotonic() < deadline:
            cli.send(b"(accel 1)(steer 1e999)")
            cli.drain_latest()
            time.sleep(0.002)
        tail = proc.stderr_tail()
        assert "every datagram of the client was rejected for 50 steps" in tail
        assert "1e999" in tail
    finally:
        proc.close()
