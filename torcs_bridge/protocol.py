"""The SCR protocol: pure encode/decode between datagrams (bytes) and typed values.

Client to server: ``ID(init a1 ... a19)`` once, then one action per step,
``(accel a)(brake b)(gear g)(steer s)(clutch c)(focus f)(meta m)``. Server to client:
``***identified***``, one sensor message per step (``(name v ...)`` groups), and
``***shutdown***`` / ``***restart***``.

The action and identification grammars here are exactly the robot's (``robot/scr_proto.cpp``),
which reads what the SCR server reads: whitespace (space, tab, CR, LF) around groups and
values, trailing whitespace and NULs, groups other than the seven action fields skipped
(their body may hold anything but parentheses and NUL), ``focus`` with one or five values
(the first is used), client ids of ``[A-Za-z0-9_-]``. The values used stay strict: numbers
``[-+]?(digits[.digits*]|.digits)([eE][-+]?digits)?`` of at most 40 characters, finite;
each action field at most once; gear an integer in -1..6; meta 0 or 1; continuous fields
clipped; at least one action field. The fuzz tests check that both sides give the same
verdict.

Units (SCR): angle rad, positive when the track axis points to the left of the car's
heading (track tangent minus car yaw, as SCR's server computes it); rangefinder angles in deg
with positive to the RIGHT of the car axis (SCR's ``sensors.cpp`` convention); trackPos
+1 at the left edge; speeds km/h in the car frame; rpm as SCR reports it (engine rad/s x 10).
"""

from __future__ import annotations

import math
import operator
import re
from dataclasses import dataclass

import numpy as np

from sim_track import gearbox as sgearbox
from sim_track import obs as sobs

MAX_DATAGRAM = 1000  # as SCR's UDP_MSGLEN and the robot's limit for client datagrams
IDENTIFIED = b"***identified***"
SHUTDOWN = b"***shutdown***"
RESTART = b"***restart***"

# Sensor groups the server sends each step, with their number of values.
SENSOR_ARITY = {
    "angle": 1, "curLapTime": 1, "damage": 1, "distFromStart": 1, "distRaced": 1, "fuel": 1,
    "gear": 1, "lastLapTime": 1, "opponents": 36, "racePos": 1, "rpm": 1, "speedX": 1,
    "speedY": 1, "speedZ": 1, "track": 19, "trackPos": 1, "wheelSpinVel": 4, "z": 1,
    "focus": 5,
}
# Extra groups our robot appends (client timeouts, ignored datagrams); optional.
EXTRA_ARITY = {"scrTimeouts": 1, "scrIgnored": 1}
ACTION_FIELDS = ("accel", "brake", "gear", "steer", "clutch", "focus", "meta")

_NUM = rb"[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_NUM_RE = re.compile(_NUM)
_WS = b" \t\r\n"
_WS_RUN = re.compile(rb"[ \t\r\n]*")
_GROUP_RE = re.compile(rb"\(([A-Za-z][A-Za-z0-9_]*)(\)|[ \t\r\n][^()\x00]*\))")
_SPLIT_RE = re.compile(rb"[ \t\r\n]+")
_INIT_RE = re.compile(rb"([A-Za-z0-9_-]{1,32})\(init((?:[ \t\r\n]+" + _NUM
                      + rb"){19})[ \t\r\n]*\)")
MAX_NUMBER_CHARS = 40  # as the robot's scanner
FIELD_VALUES = {"focus": (1, 5)}  # allowed value counts; every other field takes one


class ProtocolError(ValueError):
    """A datagram that does not follow the SCR protocol; the message says what was wrong."""


@dataclass(frozen=True)
class Action:
    """One SCR action (robot defaults for absent fields)."""

    accel: float = 0.0
    brake: float = 0.0
    gear: int = 1
    steer: float = 0.0
    clutch: float = 0.0
    focus: float = 360.0
    meta: int = 0


def _fmt(v: float) -> str:
    return f"{v:.6f}"


def encode_init(angles: tuple[float, ...] | np.ndarray, bot_id: str = "SCR") -> bytes:
    """``ID(init a1 ... a19)`` for 19 rangefinder angles in [-90, 90] deg."""
    angles = [float(a) for a in angles]
    if len(angles) != sobs.N_RANGEFINDERS:
        raise ValueError(f"angles: need {sobs.N_RANGEFINDERS} values, got {len(angles)}")
    bad = [a for a in angles if not (-90.0 <= a <= 90.0)]
    if bad:
        raise ValueError(f"angles: each must lie in [-90, 90] deg, got {bad}")
    if not re.fullmatch(r"[A-Za-z0-9_-]{1,32}", bot_id):
        raise ValueError(f"bot_id: 1-32 of [A-Za-z0-9_-], got {bot_id!r}")
    return f"{bot_id}(init {' '.join(_fmt(a) for a in angles)})".encode()


def decode_init(data: bytes) -> tuple[float, ...]:
    """The 19 angles of an identification datagram; ProtocolError when malformed."""
    if len(data) > MAX_DATAGRAM:
        raise ProtocolError(f"init: {len(data)} bytes, more than {MAX_DATAGRAM}")
    m = _INIT_RE.fullmatch(_strip_tail(data))
    if m is None:
        raise ProtocolError("init: expected ID(init a1 ... a19) with 19 numbers")
    tokens = _SPLIT_RE.split(m.group(2).strip(_WS))
    if any(len(t) > MAX_NUMBER_CHARS for t in tokens):
        raise ProtocolError(f"init: a number longer than {MAX_NUMBER_CHARS} characters")
    angles = tuple(float(t) for t in tokens)
    if any(not math.isfinite(a) or not -90.0 <= a <= 90.0 for a in angles):
        raise ProtocolError("init: every angle must be finite and in [-90, 90] deg")
    return angles


def encode_action(
    steer: float, accel: float, brake: float, gear: int, clutch: float = 0.0, meta: int = 0
) -> bytes:
    """One action datagram (focus omitted: no focus sensors)."""
    return (
        f"(accel {accel:.6f})(brake {brake:.6f})(gear {int(gear)})(steer {steer:.6f})"
        f"(clutch {clutch:.6f})(meta {int(meta)})"
    ).encode()


def _clip(v: float, lo: float, hi: float) -> float:
    return lo if v < lo else hi if v > hi else v


def _strip_tail(data: bytes) -> bytes:
    """The datagram without trailing whitespace and NULs."""
    return data.rstrip(_WS + b"\x00")


def _field_values(name: str, body: bytes) -> list[float]:
    """The numbers of a used group's body (between its name and ')'), checked."""
    tokens = _SPLIT_RE.split(body[:-1].strip(_WS)) if body[:-1].strip(_WS) else []
    allowed = FIELD_VALUES.get(name, (1,))
    if len(tokens) not in allowed:
        raise ProtocolError(f"action: {name} takes {' or '.join(map(str, allowed))} values, "
                            f"got {len(tokens)}")
    for t in tokens:
        if len(t) > MAX_NUMBER_CHARS or _NUM_RE.fullmatch(t) is None:
            raise ProtocolError(f"action: {name}: {t[:20]!r} is not a number")
    values = [float(t) for t in tokens]
    if not all(math.isfinite(v) for v in values):
        raise ProtocolError(f"action: {name} is not finite")
    return values


def decode_action(data: bytes) -> Action:
    """Parse an action datagram with the robot's rules; ProtocolError names the problem."""
    if len(data) > MAX_DATAGRAM:
        raise ProtocolError(f"action: {len(data)} bytes, more than {MAX_DATAGRAM}")
    body = _strip_tail(data)
    pos = _WS_RUN.match(body).end()
    fields: dict[str, float] = {}
    while pos < len(body):
        m = _GROUP_RE.match(body, pos)
        if m is None:
            raise ProtocolError(f"action: malformed group at byte {pos}")
        name = m.group(1).decode()
        pos = _WS_RUN.match(body, m.end()).end()
        if name not in ACTION_FIELDS:
            continue  # the SCR server reads only its fields
        if name in fields:
            raise ProtocolError(f"action: field {name!r} given twice")
        fields[name] = _field_values(name, m.group(2))[0]
    if not fields:
        raise ProtocolError(f"action: no action fields; allowed {ACTION_FIELDS}")
    gear = fields.get("gear", 1.0)
    if gear != math.floor(gear) or not -1 <= gear <= 6:
        raise ProtocolError(f"action: gear must be an integer in -1..6, got {gear}")
    meta = fields.get("meta", 0.0)
    if meta not in (0.0, 1.0):
        raise ProtocolError(f"action: meta must be 0 or 1, got {meta}")
    return Action(
        accel=_clip(fields.get("accel", 0.0), 0.0, 1.0),
        brake=_clip(fields.get("brake", 0.0), 0.0, 1.0),
        gear=int(gear),
        steer=_clip(fields.get("steer", 0.0), -1.0, 1.0),
        clutch=_clip(fields.get("clutch", 0.0), 0.0, 1.0),
        focus=fields.get("focus", 360.0),
        meta=int(meta),
    )


def decode_sensors(data: bytes) -> dict[str, tuple[float, ...]]:
    """Parse a sensor message into {name: values}; ProtocolError when malformed.

    Every standard SCR sensor must be present with its arity; extra groups with
    alphabetic names are kept (known extras are arity-checked too).
    """
    if data in (SHUTDOWN, RESTART, IDENTIFIED):
        raise ProtocolError(f"sensors: got the control message {data.decode()}")
    if len(data) > 4 * MAX_DATAGRAM:
        raise ProtocolError(f"sensors: {len(data)} bytes is too long")
    if data.endswith(b"\x00"):
        data = data[:-1]
    if len(data) < 2 or data[:1] != b"(" or data[-1:] != b")":
        raise ProtocolError("sensors: expected (name v ...) groups")
    if b"_" in data:
        raise ProtocolError("sensors: '_' is not allowed in a number")
    out: dict[str, tuple[float, ...]] = {}
    for group in data[1:-1].split(b")("):
        parts = group.split(b" ")
        name_b = parts[0]
        if not name_b.isalpha():
            raise ProtocolError(f"sensors: bad group name {name_b[:20]!r}")
        name = name_b.decode("ascii")
        try:
            vals = tuple(float(t) for t in parts[1:])
        except ValueError:
            raise ProtocolError(f"sensors: {name}: values are not numbers") from None
        if not vals or not all(math.isfinite(v) for v in vals):
            raise ProtocolError(f"sensors: {name}: need finite numbers")
        want = SENSOR_ARITY.get(name) or EXTRA_ARITY.get(name)
        if want is not None and len(vals) != want:
            raise ProtocolError(f"sensors: {name}: {want} values expected, got {len(vals)}")
        if name in out:
            raise ProtocolError(f"sensors: {name} given twice")
        out[name] = vals
    missing = [k for k in SENSOR_ARITY if k not in out]
    if missing:
        raise ProtocolError(f"sensors: missing {missing}")
    return out


# The groups the fast path decodes, in this order: the first 29 values are the observation's
# raw sensors in sim_track.obs order, then distRaced (m) and scrTimeouts.
CORE_GROUPS = (
    ("angle", 1), ("track", 19), ("trackPos", 1), ("speedX", 1), ("speedY", 1), ("speedZ", 1),
    ("wheelSpinVel", 4), ("rpm", 1), ("distRaced", 1), ("scrTimeouts", 1),
)
CORE_LEN = sum(n for _, n in CORE_GROUPS)
CORE_DIST = 29
CORE_TIMEOUTS = 30
_CORE_NAMES = tuple(n.encode() for n, _ in CORE_GROUPS)
_CORE_ARITY = tuple(n for _, n in CORE_GROUPS)


def _core_layout() -> tuple[tuple[int, bytes], ...]:
    pos, out = 0, []
    for name, n in CORE_GROUPS:
        out.append((pos, name.encode()))
        pos += n + 1
    return tuple(out)


_LAYOUT = _core_layout()
_LAYOUT_VALUES = tuple(
    i for (p, _), (_, n) in zip(_LAYOUT, CORE_GROUPS, strict=True) for i in range(p + 1, p + 1 + n)
)
_take_values = operator.itemgetter(*_LAYOUT_VALUES)


def decode_core(data: bytes) -> list[float]:
    """Fast path: only the CORE_GROUPS values (CORE_LEN floats); ProtocolError if malformed.

    Other groups are not parsed. ``scrTimeouts`` is 0 when the server does not send it.
    When the message starts with the core groups in CORE_GROUPS order (as our robot sends
    them) the tokens are taken by position; otherwise the groups are looked up by name.
    """
    if data[:1] == b"(" and data[-1:] == b")" and b"_" not in data:
        toks = data[1:-1].replace(b")(", b" ").split(b" ")
        if len(toks) > _LAYOUT_VALUES[-1] and all(toks[p] == n for p, n in _LAYOUT):
            try:
                nums = list(map(float, _take_values(toks)))
            except ValueError:
                raise ProtocolError("sensors: values are not numbers") from None
            if not math.isfinite(sum(nums)):
                raise ProtocolError("sensors: values must be finite")
            return nums
    return _decode_core_by_name(data)


def _decode_core_by_name(data: bytes) -> list[float]:
    if data[:1] != b"(" or data[-1:] != b")":
        if data in (SHUTDOWN, RESTART, IDENTIFIED):
            raise ProtocolError(f"sensors: got the control message {data.decode()}")
        raise ProtocolError("sensors: expected (name v ...) groups")
    groups = dict(g.partition(b" ")[::2] for g in data[1:-1].split(b")("))
    groups.setdefault(b"scrTimeouts", b"0")
    try:
        parts = [groups[k] for k in _CORE_NAMES]
    except KeyError as e:
        raise ProtocolError(f"sensors: missing {e.args[0].decode()}") from None
    for name, part, n in zip(_CORE_NAMES, parts, _CORE_ARITY, strict=True):
        if part.count(b" ") != n - 1:
            raise ProtocolError(f"sensors: {name.decode()}: {n} values expected")
    joined = b" ".join(parts)
    if b"_" in joined:
        raise ProtocolError("sensors: '_' is not allowed in a number")
    try:
        nums = list(map(float, joined.split(b" ")))
    except ValueError:
        raise ProtocolError("sensors: values are not numbers") from None
    if not math.isfinite(sum(nums)):
        raise ProtocolError("sensors: values must be finite")
    return nums


def sensors_to_obs(sensors: dict[str, tuple[float, ...]]) -> np.ndarray:
    """The shared 29-value observation (sim_track.obs.build_obs) from decoded sensors."""
    return sobs.build_obs(
        sensors["angle"][0],
        sensors["track"],
        sensors["trackPos"][0],
        sensors["speedX"][0],
        sensors["speedY"][0],
        sensors["speedZ"][0],
        sensors["wheelSpinVel"],
        sensors["rpm"][0],
        xp=np,
    )


GEAR_UP_KMH = sgearbox.GEAR_UP_KMH  # the shared gearbox rule (sim_track.gearbox)


def auto_gear(speed_x_kmh: float | np.ndarray) -> int | np.ndarray:
    """Gear by speed, ``sim_track.gearbox.gear_for`` (the JAX car's rule): 1, then +1 above
    50/80/110/140/170 km/h, as the common gym_torcs client."""
    g = sgearbox.gear_for(np.asarray(speed_x_kmh, np.float64))
    return int(g) if np.ndim(g) == 0 else g.astype(np.int32)
