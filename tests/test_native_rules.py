"""The C++ step's episode rules (torcs_bridge/native/woa_step.cc, `write_row`) are
sim_track.rules' (`check_float`, `check` with plain floats and with NumPy), reading by
reading, under several rule sets: off the road, backwards, no progress, truncation at
max_steps, too many client timeouts; with no TORCS process (a local UDP socket plays the
server)."""

from __future__ import annotations

import itertools
import math
import socket

import jax.numpy as jnp
import numpy as np
import pytest

from sim_track import rules as R
from torcs_bridge import native, protocol
from torcs_bridge.pool import _ACTION_HIGH, _ACTION_LOW, PACKED_WIDTH, unpack

MAX_TIMEOUTS = 3
ANGLES = [0.0, 0.01, -0.3, math.pi / 3, 1.5, math.pi / 2, 1.58, 3.0, -2.5]
TRACK_POS = [0.0, 0.999, 1.0, 1.0000001, -1.2, 2.5]
SPEEDS = [-5.0, 0.0, 4.99, 5.0, 10.0, 120.0]
TIMEOUTS = [0.0, 3.0, 4.0]
RULES = [R.rules("paper"), R.rules("reference"),
         R.rules("paper", no_progress_steps=2, max_steps=3),
         R.rules("reference", offroad_ends=True, min_progress_kmh=10.0, no_progress_steps=1)]


@pytest.fixture(scope="module", autouse=True)
def native_built():
    """Fail (not skip): the install builds the native step."""
    if not native.available():
        pytest.fail(f"native TORCS step unavailable ({native.load_error()}): "
                    "run python -m torcs_bridge.install")


def _message(angle: float, track_pos: float, speed_x: float, timeouts: float) -> bytes:
    """An SCR message in the robot's group order, values written exactly (repr)."""
    groups = [("angle", [angle]), ("track", [5.0] * 19), ("trackPos", [track_pos]),
              ("speedX", [speed_x]), ("speedY", [0.5]), ("speedZ", [0.0]),
              ("wheelSpinVel", [1.0] * 4), ("rpm", [2000.0]), ("distRaced", [12.5]),
              ("scrTimeouts", [timeouts])]
    return b"".join(b"(" + n.encode() + b"".join(b" " + repr(float(v)).encode() for v in vs)
                    + b")" for n, vs in groups)


@pytest.fixture
def udp():
    """(server, client): the client socket, connected to the server, is the car's."""
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", 0))
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.connect(server.getsockname())
    server.setblocking(False)
    try:
        yield server, client
    finally:
        client.close()
        server.close()


@pytest.mark.parametrize("rules", RULES, ids=["paper", "reference", "short", "strict"])
def test_the_native_step_applies_sim_track_rules(udp, rules):
    server, client = udp
    bridge = native.Bridge(1)
    config = native.config_id("aalborg", rules)
    bridge.configure((rules.max_steps, rules.min_progress_kmh, rules.no_progress_steps,
                      MAX_TIMEOUTS, rules.offroad_ends), _ACTION_LOW, _ACTION_HIGH,
                     protocol.GEAR_UP_KMH, 0.0, 1.0, config)
    actions, dep = jnp.zeros((1, 3), jnp.float32), jnp.zeros((), jnp.int32)
    counters = sorted({(0, 0), (rules.max_steps - 1, 0),
                       (0, max(rules.no_progress_steps - 1, 0))})
    rows, want = [], []
    try:
        for reading, (t0, np0) in itertools.product(
                itertools.product(ANGLES, TRACK_POS, SPEEDS, TIMEOUTS), counters):
            msg = _message(*reading)
            c = protocol.decode_core(msg)  # what the Python pool reads
            bridge.set_slot(0, client.fileno(), c, t=t0, no_progress=np0)
            server.sendto(msg, client.getsockname())
            packed, status = native.step(bridge.handle, config, PACKED_WIDTH, actions, dep)
            try:
                while True:
                    server.recv(65536)  # drop the action datagrams
            except BlockingIOError:
                pass
            term, off, back, stuck, count = R.check_float(c[20], c[0], c[21], np0, rules)
            assert (term, off, back, stuck, count) == R.check(c[20], c[0], c[21], np0, rules)
            invalid = c[protocol.CORE_TIMEOUTS] > MAX_TIMEOUTS
            trunc = (t0 + 1 >= rules.max_steps or invalid) and not term
            assert int(status[0]) == (1 if term or trunc else 0), reading
            rows.append(np.asarray(packed))
            want.append((term, trunc, t0 + 1, count, off, back, stuck, invalid))
            assert bridge.get_slot(0)[1:3] == (t0 + 1, count)
    finally:
        bridge.close()
    got = unpack(np.concatenate(rows))
    names = ("terminated", "truncated", "t", "no_progress_count", "off_track", "backwards",
             "no_progress", "invalid")
    want = np.asarray(want)
    for j, name in enumerate(names):
        np.testing.assert_array_equal(got[name], want[:, j].astype(got[name].dtype),
                                      err_msg=name)
    # every rule fired somewhere, and not everywhere
    for name in ("terminated", "truncated", "off_track", "backwards", "invalid"):
        assert 0 < int(np.sum(got[name])) < len(want), name
    if rules.no_progress_steps:
        assert 0 < int(np.sum(got["no_progress"])) < len(want)


def test_the_rules_agree_in_numpy_and_plain_floats():
    """`check` on NumPy arrays (the vectorised spelling) equals `check_float` on a grid."""
    grid = np.asarray(list(itertools.product(ANGLES, TRACK_POS, SPEEDS, [0, 1, 99])), float)
    for rules in RULES:
        out = R.check(grid[:, 1], grid[:, 0], grid[:, 2], grid[:, 3].astype(int), rules, xp=np)
        for i, (a, tp, sx, n0) in enumerate(grid):
            want = R.check_float(tp, a, sx, int(n0), rules)
            assert tuple(np.asarray(o)[i].item() for o in out) == want, (a, tp, sx, n0)
