"""The native env step (torcs_bridge/native/woa_step.cc, an XLA FFI handler), with no TORCS
process (the track list of the installed TORCS data is used):
its decoder and encoder against protocol's (fuzzed), and the whole step against a fake SCR
server on a local UDP socket (normal replies, late ones, control messages, messages left to
Python, a pool reset for other params), compared with the Python pool's step."""

from __future__ import annotations

import random
import socket
import threading

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tests.test_torcs_protocol import SAMPLE, fuzz_corpus, mutate
from torcs_bridge import native, protocol, scripted
from torcs_bridge.batch_env import TorcsBatchEnv, TorcsState
from torcs_bridge.client import ScrClient
from torcs_bridge.pool import PACKED_WIDTH, EpisodeRules, TorcsPool, unpack


@pytest.fixture(scope="module", autouse=True)
def native_built():
    """Fail (not skip): the install builds the native step."""
    if not native.available():
        pytest.fail(f"native TORCS step unavailable ({native.load_error()}): "
                    "run python -m torcs_bridge.install")


def test_fuzz_native_decoder_takes_a_subset_of_python_with_equal_values():
    rng = random.Random(3)
    corpus = fuzz_corpus(3000, seed=4) + [mutate(rng, SAMPLE) for _ in range(7000)]
    corpus += [SAMPLE, SAMPLE[:-1], SAMPLE + b" ", SAMPLE.replace(b"(angle", b"(angle ")]
    taken = agreed_rejections = 0
    for d in corpus:
        got = native.decode_core(d)
        try:
            want = protocol.decode_core(d)
        except protocol.ProtocolError:
            want = None
        if got is not None:
            taken += 1
            assert want is not None, d  # never accepts what Python rejects
            assert got == want, d       # same doubles
        elif want is None:
            agreed_rejections += 1
    assert native.decode_core(SAMPLE) == protocol.decode_core(SAMPLE)
    assert taken > 1000 and agreed_rejections > 5000  # both outcomes exercised


def test_native_action_encoding_is_protocols():
    rng = random.Random(5)
    vals = [0.0, -0.0, 1.0, -1.0, 0.5, 1e-7, -5e-7, 0.1234565, 0.9999995, 123.25]
    for _ in range(3000):
        steer, accel, brake = (rng.choice(vals) if rng.random() < 0.3 else rng.uniform(-2, 2)
                               for _ in range(3))
        gear = rng.randint(-1, 6)
        assert native.encode_action(steer, accel, brake, gear) == \
            protocol.encode_action(steer, accel, brake, gear)


# ---- a fake SCR server ----------------------------------------------------------------------
class FakeProc:
    """Stands in for a TorcsProcess (alive, nothing to end)."""

    def alive(self) -> bool:
        return True

    def close(self, grace_s: float = 0.0) -> None:
        pass


def _message(speed_x: float, dist: float, by_name: bool = False) -> bytes:
    groups = [("angle", [0.01]), ("track", [5.0 + i for i in range(19)]),
              ("trackPos", [0.1]), ("speedX", [speed_x]), ("speedY", [0.5]), ("speedZ", [0.0]),
              ("wheelSpinVel", [1.0, 2.0, 3.0, 4.0]), ("rpm", [2000.0]), ("distRaced", [dist]),
              ("scrTimeouts", [0.0])]
    if by_name:
        groups = groups[::-1]  # Python's by-name decoder takes it, the native one does not
    return b"".join(b"(" + name.encode() + b"".join(b" %.4f" % v for v in vs) + b")"
                    for name, vs in groups)


@pytest.fixture
def fake():
    """(benv, server socket, pool) of one car whose 'TORCS' is a local UDP socket."""
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    server.settimeout(2.0)
    pool = TorcsPool(1, prelaunch=False, step_timeout_s=2.0)
    s = pool.slots[0]
    s.cli = ScrClient(server.getsockname()[1], timeout_s=2.0)
    s.proc = FakeProc()
    s.core = protocol.decode_core(_message(10.0, 1.0))
    pool.rules = EpisodeRules(max_steps=1000, no_progress_steps=0)
    pool._ready = True
    benv = TorcsBatchEnv(1, pool=pool, host_call_mode="native")
    try:
        yield benv, server, pool
    finally:
        pool.close()
        server.close()


def _stepper(benv: TorcsBatchEnv):
    params = benv.default_params(track="aalborg", max_steps=1000, no_progress_steps=0)
    keys = jax.random.split(jax.random.key(0), 1)
    return jax.jit(lambda st, a: benv.step(keys, st, a, params))


def test_fake_server_native_step_cases_equal_the_python_step(fake):
    benv, server, pool = fake
    step = _stepper(benv)
    st = TorcsState(jnp.zeros(1, jnp.int32), jnp.zeros(1, jnp.int32), jnp.zeros(1))
    # the same step through Python: a twin pool fed the same messages
    twin_server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    twin_server.bind(("127.0.0.1", 0))
    twin = TorcsPool(1, prelaunch=False, step_timeout_s=2.0)
    ts = twin.slots[0]
    ts.cli, ts.proc = ScrClient(twin_server.getsockname()[1], timeout_s=2.0), FakeProc()
    ts.core, twin.rules, twin._ready = list(pool.slots[0].core), pool.rules, True
    cases = [("ok", [_message(20.0, 2.0)]),
             ("identified first", [protocol.IDENTIFIED, _message(30.0, 3.5)]),
             ("by name", [_message(40.0, 5.0, by_name=True)]),
             ("late", "late")]
    a = jnp.array([[0.25, 0.7, 0.0]], jnp.float32)
    seen = []
    try:
        for k, (name, msgs) in enumerate(cases):
            before = benv.calls["finish_native"]
            late = [_message(50.0 + k, 7.0 + k)] if msgs == "late" else None
            for m in msgs if late is None else []:
                server.sendto(m, pool.slots[0].cli.sock.getsockname())
                twin_server.sendto(m, ts.cli.sock.getsockname())
            if late:  # sent after the native step's 50 ms wait: Python finishes the step
                threading.Timer(0.2, server.sendto,
                                (late[0], pool.slots[0].cli.sock.getsockname())).start()
                twin_server.sendto(late[0], ts.cli.sock.getsockname())
            obs, st, r, te, tr, info = jax.device_get(step(st, a))
            rows = twin.step_packed(np.asarray(a))
            want = unpack(rows)
            for key in ("distance", "distance_raced", "terminal_obs", "off_track", "fault"):
                np.testing.assert_array_equal(info[key], want[key], err_msg=f"{name}: {key}")
            np.testing.assert_array_equal(obs, want["obs"], err_msg=name)
            assert (te, tr) == (want["terminated"], want["truncated"])
            # the reward is computed by XLA from the row: compare with XLA's on the twin's row
            np.testing.assert_array_equal(r, jax.jit(lambda p: unpack(p, jnp)["reward"])(rows))
            assert int(st.t[0]) == k + 1
            sent, _ = server.recvfrom(65536)
            assert sent == twin_server.recvfrom(65536)[0] == protocol.encode_action(
                0.25, float(np.float32(0.7)), 0.0, 1)
            seen.append((name, benv.calls["finish_native"] - before))
        # Python ran only where the native step left the car to it
        assert seen == [("ok", 0), ("identified first", 0), ("by name", 1), ("late", 1)]
        assert len(pool.native.history(0)) == len(cases)
        assert pool.native.history(0) == ts.history
    finally:
        ts.cli.close()
        twin_server.close()


def test_native_step_sends_the_hysteresis_gear_as_the_python_step(fake):
    """With a gearbox margin of 3 km/h both steps shift up above 50 and down below 47 only."""
    benv, server, pool = fake
    pool.gear_margin = 3.0
    pool.use_native()
    pool._configure_native()
    step = _stepper(benv)
    st = TorcsState(jnp.zeros(1, jnp.int32), jnp.zeros(1, jnp.int32), jnp.zeros(1))
    a = jnp.array([[0.0, 1.0, 0.0]], jnp.float32)
    sent, python, gear, speed = [], [], 1, 10.0  # the fixture's first message: 10 km/h
    for k, v in enumerate((51.0, 49.0, 48.0, 46.0, 10.0)):
        server.sendto(_message(v, 2.0 + k), pool.slots[0].cli.sock.getsockname())
        _, st, *_ = jax.device_get(step(st, a))
        sent.append(server.recvfrom(65536)[0])
        gear = scripted.gear_for(speed, gear, 3.0)  # what the Python step sends
        python.append(protocol.encode_action(0.0, 1.0, 0.0, gear))
        speed = v
    gears = [int(m.split(b"(gear ")[1].split(b")")[0]) for m in sent]
    # the gear of step k is chosen from the speed before it (10, 51, 49, 48, 46 km/h)
    assert gears == [1, 2, 2, 2, 1]
    assert sent == python
    assert pool.native.get_slot(0)[3] == 1


def test_fake_server_control_message_and_params_mismatch(fake):
    benv, server, pool = fake
    st = TorcsState(jnp.zeros(1, jnp.int32), jnp.zeros(1, jnp.int32), jnp.zeros(1))
    a = jnp.zeros((1, 3), jnp.float32)
    raw_step = jax.jit(lambda a, d: native.step(
        pool.native.handle, pool.native_config("aalborg", pool.rules), PACKED_WIDTH, a, d))
    rows, status = raw_step(a, st.t)
    assert int(status[0]) == native.STATUS["pending"]  # nothing queued: left to Python
    server.recvfrom(65536)
    server.sendto(protocol.SHUTDOWN, pool.slots[0].cli.sock.getsockname())
    rows, status = raw_step(a, st.t)
    assert int(status[0]) == native.STATUS["over"]
    server.recvfrom(65536)
    # a step for other params than the pool's reset: nothing is sent, Python raises
    other = benv.default_params(track="aalborg", max_steps=5)
    keys = jax.random.split(jax.random.key(0), 1)
    with pytest.raises(Exception, match="after a reset"):
        jax.block_until_ready(jax.jit(lambda st, a: benv.step(keys, st, a, other))(st, a))
    server.settimeout(0.2)
    with pytest.raises(TimeoutError):
        server.recvfrom(65536)
    # a non-finite action: the native step sends nothing either and leaves the step to Python
    rows, status = raw_step(a.at[0, 0].set(jnp.nan), st.t)
    assert int(status[0]) == native.STATUS["not_ready"]


def test_native_slot_state_round_trip():
    b = native.Bridge(2)
    try:
        core = [float(i) * 0.5 for i in range(protocol.CORE_LEN)]
        b.set_slot(1, 7, core, 12, 3, 4)
        assert b.get_slot(1) == (core, 12, 3, 4)
        hist = [protocol.encode_action(0.1 * k, 0.5, 0.0, 1) for k in range(5)]
        b.set_history(1, hist)
        assert b.history(1) == hist and b.history(0) == []
        b.set_history(1, [])
        assert b.history(1) == []
    finally:
        b.close()


def test_pool_status_codes_are_natives():
    from torcs_bridge import pool as pool_mod

    assert pool_mod._NATIVE == native.STATUS


def test_install_builds_the_native_step_and_drops_stale_builds(tmp_path):
    from torcs_bridge import install, paths

    stale = tmp_path / "native" / "0123456789abcdef"
    stale.mkdir(parents=True)
    (stale / paths.NATIVE_LIB).write_text("an older build")
    lib = install.build_native(tmp_path)
    assert lib.exists() and lib.stat().st_size > 10_000
    assert lib.parent.name == paths.native_hash() and not stale.exists()
