"""SCR protocol: encode/decode, and >= 10,000 random/mutated datagrams against the robot's
C parsers (robot/scr_proto.cpp, built here with g++) and the Python decoders. No TORCS."""

from __future__ import annotations

import random
import shutil
import struct
import subprocess

import numpy as np
import pytest

from sim_track import obs as sobs
from torcs_bridge import paths, pool, protocol
from torcs_bridge.install import source_hash

SAMPLE = (
    b"(angle -0.002885)(track 7.0467 15.2214 23.7130 40.0627 68.7985 107.4617 153.5226 "
    b"186.3020 189.3504 191.4732 193.0998 194.3767 195.7298 122.8091 74.8058 42.0392 "
    b"24.3938 15.4966 7.0957)(trackPos 0.000580)(speedX -0.0166)(speedY 0.0447)"
    b"(speedZ 0.0007)(wheelSpinVel -2.1908 2.1542 -4.1837 4.2089)(rpm 942.48)"
    b"(distRaced 0.0000)(scrTimeouts 0)(scrIgnored 0)(curLapTime 0.018)(damage 0)"
    b"(distFromStart 0.001)(fuel 94.000)(gear 0)(lastLapTime 0.000)(opponents"
    + b" 200.0" * 36
    + b")(racePos 1)(z 0.3338)(focus -1.0000 -1.0000 -1.0000 -1.0000 -1.0000)"
)


def test_decode_sample_and_core_agree():
    s = protocol.decode_sensors(SAMPLE)
    core = protocol.decode_core(SAMPLE)
    assert len(core) == protocol.CORE_LEN
    assert core[0] == s["angle"][0] and core[1:20] == list(s["track"])
    assert core[21] == s["speedX"][0] and core[28] == s["rpm"][0]
    # a message in another group order goes through the by-name path, same values
    groups = SAMPLE[1:-1].split(b")(")
    shuffled = b"(" + b")(".join(reversed(groups)) + b")"
    assert protocol.decode_core(shuffled) == core
    assert protocol.decode_sensors(shuffled) == s


def test_obs_scale_equals_build_obs():
    core = np.random.default_rng(0).normal(size=(7, protocol.CORE_LEN)) * 100
    ref = sobs.build_obs(core[:, 0], core[:, 1:20], core[:, 20], core[:, 21], core[:, 22],
                         core[:, 23], core[:, 24:28], core[:, 28], xp=np)
    np.testing.assert_allclose(pool.raw_obs(core), ref, rtol=1e-6)


@pytest.mark.parametrize(
    "bad, words",
    [
        (b"(angle 1)", "missing"),
        (SAMPLE.replace(b"(trackPos 0.000580)", b"(trackPos 0.1 0.2)"), "trackPos"),
        (SAMPLE.replace(b"0.000580", b"nan"), "finite"),
        (SAMPLE.replace(b"0.000580", b"1_0"), "'_'"),
        (b"***shutdown***", "control"),
        (b"garbage", "groups"),
    ],
)
def test_decode_sensors_errors_name_the_problem(bad, words):
    with pytest.raises(protocol.ProtocolError, match=words):
        protocol.decode_sensors(bad)
    with pytest.raises(protocol.ProtocolError):
        protocol.decode_core(bad)


def test_action_roundtrip_and_errors():
    a = protocol.decode_action(protocol.encode_action(0.25, 0.5, 0.125, 3, 0.0, meta=1))
    assert (a.steer, a.accel, a.brake, a.gear, a.meta) == (0.25, 0.5, 0.125, 3, 1)
    assert protocol.decode_action(b"(steer 5)").steer == 1.0  # clipped like the robot
    for bad, word in [(b"(gear 1.5)", "gear"), (b"(meta 2)", "meta"),
                      (b"(foo 1)", "no action fields"), (b"(steer 1)(steer 2)", "twice"),
                      (b"", "no action fields"), (b"(steer 1e999)", "finite"),
                      (b"(steer nan)", "not a number"), (b"(steer 1 2)", "1 values"),
                      (b"(focus 1 2 3)", "1 or 5 values")]:
        with pytest.raises(protocol.ProtocolError, match=word):
            protocol.decode_action(bad)


def test_init_roundtrip_and_errors():
    msg = protocol.encode_init(sobs.DEFAULT_RANGEFINDER_ANGLES_DEG)
    assert protocol.decode_init(msg) == sobs.DEFAULT_RANGEFINDER_ANGLES_DEG
    with pytest.raises(ValueError, match="angles"):
        protocol.encode_init((0.0,) * 18)
    with pytest.raises(ValueError, match=r"\[-90, 90\]"):
        protocol.encode_init((100.0,) * 19)
    with pytest.raises(protocol.ProtocolError):
        protocol.decode_init(msg.replace(b"init", b"int"))


def test_auto_gear():
    assert protocol.auto_gear(0.0) == 1 and protocol.auto_gear(60.0) == 2
    assert list(protocol.auto_gear(np.array([10.0, 90.0, 200.0]))) == [1, 3, 6]


# ---- fuzzing ------------------------------------------------------------------------------

# snakeoil3's message formats (gym_torcs's client): its init, its default action (every
# non-list value as %.3f, focus as five integers) and its action with meta = 1
SNAKEOIL_INIT = b"SCR(init -45 -19 -12 -7 -4 -2.5 -1.7 -1 -.5 0 .5 1 1.7 2.5 4 7 12 19 45)"
SNAKEOIL_ACTION = (b"(accel 0.200)(brake 0.000)(clutch 0.000)(gear 1.000)(steer 0.000)"
                   b"(focus -90 -45 0 45 90)(meta 0.000)")
SNAKEOIL_META = SNAKEOIL_ACTION.replace(b"(meta 0.000)", b"(meta 1.000)")
VALID_ACTIONS = [
    protocol.encode_action(0.1, 0.9, 0.0, 2),
    b"(accel 1)(brake 0)(gear -1)(steer -0.5)(clutch 0.25)(focus 30)(meta 0)",
    b" (steer .5) (accel 1.)  (gear 6)\x00",
    b"(meta 1)",
    SNAKEOIL_ACTION,
    b"(steer\t-0.25)\t(view 1 2 x)(accel 0.5)\r\n",
]
VALID_INITS = [protocol.encode_init(sobs.DEFAULT_RANGEFINDER_ANGLES_DEG),
               b"SCR(init " + b" ".join(b"%d" % (-90 + 10 * i) for i in range(19)) + b")",
               SNAKEOIL_INIT, b"my-bot(init" + b"\t0" * 19 + b")\n\x00"]
ALPHABET = b"()-+.eE0123456789 \t\r\nacbeghilmnorstkufz_\x00\xff"


def mutate(rng: random.Random, data: bytes) -> bytes:
    """Byte flips, insertions, deletions, splices and truncations of a valid datagram."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(6)
        pos = rng.randrange(len(b) + 1)
        if op == 0 and b:
            b[min(pos, len(b) - 1)] = rng.randrange(256)
        elif op == 1:
            b[pos:pos] = bytes([rng.choice(ALPHABET)])
        elif op == 2 and b:
            del b[min(pos, len(b) - 1)]
        elif op == 3:
            b = b[:pos]
        elif op == 4:
            other = rng.choice(VALID_ACTIONS + VALID_INITS)
            b = b[:pos] + other[rng.randrange(len(other) + 1):]
        else:
            b[pos:pos] = bytes(rng.choice(ALPHABET) for _ in range(rng.randint(1, 8)))
    return bytes(b)


def fuzz_corpus(n: int, seed: int = 0) -> list[bytes]:
    """n datagrams: mutated valid actions/inits, random bytes, random protocol-alphabet
    strings, oversized ones."""
    rng = random.Random(seed)
    out: list[bytes] = []
    while len(out) < n:
        k = rng.randrange(10)
        if k < 6:
            out.append(mutate(rng, rng.choice(VALID_ACTIONS + VALID_INITS)))
        elif k == 6:
            out.append(bytes(rng.randrange(256) for _ in range(rng.randint(0, 64))))
        elif k == 7:
            out.append(bytes(rng.choice(ALPHABET) for _ in range(rng.randint(1, 80))))
        elif k == 8:
            out.append(rng.choice(VALID_ACTIONS)[:-1] * rng.randint(60, 90))  # > 1000 bytes
        else:
            out.append(rng.choice(VALID_ACTIONS + VALID_INITS))
    return out


def python_verdict(d: bytes) -> str:
    """The robot's verdict as the Python decoders predict it (A ..., I ..., X)."""
    try:
        a = protocol.decode_action(d)
        return f"A {a.accel!r} {a.brake!r} {a.gear} {a.steer!r} {a.clutch!r} {a.focus!r} {a.meta}"
    except protocol.ProtocolError:
        pass
    try:
        return "I " + " ".join(repr(x) for x in protocol.decode_init(d))
    except protocol.ProtocolError:
        return "X"


@pytest.fixture(scope="module")
def proto_check(tmp_path_factory):
    stamp = paths.read_stamp()
    built = paths.Path(stamp["build"]) / "proto_check" if stamp else None
    if built is not None and built.exists() and stamp.get("source_hash") == source_hash():
        return built  # the installed build is of these sources
    if shutil.which("g++") is None:
        pytest.skip("g++ not installed: cannot build the robot's parser driver")
    out = tmp_path_factory.mktemp("proto") / "proto_check"
    src = paths.ROBOT_SRC
    subprocess.run(["g++", "-O1", "-std=c++14", "-o", str(out), str(src / "proto_check.cpp"),
                    str(src / "scr_proto.cpp")], check=True)
    return out


def _c_float(tok: str) -> float:
    return float(tok)


def test_fuzz_c_parser_agrees_with_python(proto_check):
    corpus = fuzz_corpus(12_000)
    framed = b"".join(struct.pack("<I", len(d)) + d for d in corpus)
    res = subprocess.run([str(proto_check)], input=framed, capture_output=True, check=True,
                         timeout=60)
    lines = res.stdout.decode().splitlines()
    assert len(lines) == len(corpus)
    kinds = {"A": 0, "I": 0, "X": 0}
    for d, line in zip(corpus, lines, strict=True):
        want = python_verdict(d)
        kinds[line[0]] += 1
        assert line[0] == want[0], (d, line, want)
        if line[0] != "X":  # same values (the C side prints %.17g)
            got = [_c_float(t) for t in line.split()[1:]]
            exp = [_c_float(t) for t in want.split()[1:]]
            assert got == exp, (d, line, want)
    # the corpus exercises all three outcomes, mostly rejections
    assert kinds["X"] > 5000 and kinds["A"] > 500 and kinds["I"] > 100


def test_fuzz_client_decoders_never_crash():
    rng = random.Random(1)
    corpus = fuzz_corpus(4000, seed=2)
    corpus += [mutate(rng, SAMPLE) for _ in range(6000)]
    accepted = 0
    for d in corpus:
        for fn in (protocol.decode_sensors, protocol.decode_core):
            try:
                v = fn(d)
            except protocol.ProtocolError:
                continue
            accepted += 1
            vals = list(v.values()) if isinstance(v, dict) else [v]
            assert all(np.isfinite(np.asarray(x, float)).all() for x in vals)
    assert accepted > 100  # some mutations keep the message valid (digit flips)
    # and the next valid message still decodes
    assert protocol.decode_core(SAMPLE)[0] == -0.002885


# ---- the grammar, case by case (both parsers) ----------------------------------------------

GRAMMAR_CASES = [
    # (datagram, expected verdict: "X" or the fields that must have these values)
    (SNAKEOIL_ACTION, {"accel": 0.2, "gear": 1, "focus": -90.0, "meta": 0}),
    (SNAKEOIL_META, {"meta": 1}),
    (b"(accel 0.200)(brake 0.000)(clutch 0.000)(gear 2.000)(steer -0.125)(focus 0.000)"
     b"(meta 0.000)", {"gear": 2, "steer": -0.125, "focus": 0.0}),
    (b"(steer 0.5)\n", {"steer": 0.5}),
    (b"(steer 0.5)\r\n", {"steer": 0.5}),
    (b"(steer 0.5) \n\x00\x00", {"steer": 0.5}),
    (b"\t(steer\t0.5)\t(accel\t1 )", {"steer": 0.5, "accel": 1.0}),
    (b"(view 1 2 x)(steer -0.5)(extra)", {"steer": -0.5, "gear": 1}),
    (b"(focus 10)", {"focus": 10.0}),
    (b"(steer nan)(accel 1)", "X"),
    (b"(steer inf)", "X"),
    (b"(steer 1e999)(accel 1)", "X"),
    (b"(accel 1)(steer -nan)", "X"),
    (b"(focus 1 2)", "X"),
    (b"(focus 1 2 3 4 5 6)", "X"),
    (b"(steer 0.5)(steer 0.1)", "X"),
    (b"(view 1)", "X"),
    (b"(steer 0.5", "X"),
    (b"(steer 0.5)junk", "X"),
    (b"(gear 2.5)", "X"),
    (b"(meta 0.5)", "X"),
    (b"(x (y) 1)(steer 1)", "X"),
    (b"(steer 0.5)\x00(accel 1)", "X"),
    (b"(steer 0.5)(1x 2)", "X"),
    (b"(steer 0." + b"1" * 40 + b")", "X"),
]
INIT_CASES = [
    (SNAKEOIL_INIT, True),
    (b"my-bot_2(init" + b"\t-45" * 19 + b" )\r\n", True),
    (b"SCR(init" + b" 0" * 19 + b")\x00", True),
    (b"bad id(init" + b" 0" * 19 + b")", False),
    (b"SCR(init" + b" 0" * 18 + b")", False),
    (b"SCR(init" + b" 0" * 18 + b" 91)", False),
    (b"a" * 33 + b"(init" + b" 0" * 19 + b")", False),
]


def _run_proto_check(exe, corpus: list[bytes]) -> list[str]:
    framed = b"".join(struct.pack("<I", len(d)) + d for d in corpus)
    res = subprocess.run([str(exe)], input=framed, capture_output=True, check=True, timeout=60)
    return res.stdout.decode().splitlines()


@pytest.mark.parametrize("data, want", GRAMMAR_CASES)
def test_action_grammar_case(proto_check, data, want):
    (line,) = _run_proto_check(proto_check, [data])
    if want == "X":
        assert line == "X", (data, line)
        with pytest.raises(protocol.ProtocolError):
            protocol.decode_action(data)
        return
    a = protocol.decode_action(data)
    for name, value in want.items():
        assert getattr(a, name) == value, (data, name)
    c_values = [float(t) for t in line.split()[1:]]
    assert line[0] == "A" and c_values == [float(t) for t in python_verdict(data).split()[1:]]


@pytest.mark.parametrize("data, ok", INIT_CASES)
def test_init_grammar_case(proto_check, data, ok):
    (line,) = _run_proto_check(proto_check, [data])
    assert line[0] == ("I" if ok else "X"), (data, line)
    assert python_verdict(data)[0] == line[0]


def test_snakeoil_init_angles():
    angles = protocol.decode_init(SNAKEOIL_INIT)
    assert angles[8] == -0.5 and angles[10] == 0.5 and len(angles) == 19
