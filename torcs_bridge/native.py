"""The batched env's native step: the per-step UDP exchange in C++, as an XLA FFI call.

``torcs_bridge/native/woa_step.cc`` (built by ``python -m torcs_bridge.install``) holds, per
pool, each car's socket, last core values, episode counters and action history. One call of
``step(handle, actions, dep)`` inside a jitted program sends the N actions, receives and
decodes the N replies and applies the episode rules, writing TorcsPool.step_packed's rows;
its status row says which cars need Python (``STATUS``): a late reply, a control message, a
message the C++ decoder leaves to ``protocol.decode_core``, an episode that ended. The env
then calls ``TorcsPool.finish_native`` (one ordered host call) only on such steps, so a
normal step costs no Python at all.
"""

from __future__ import annotations

import ctypes
import functools
import threading
import zlib

import jax
import jax.numpy as jnp
import numpy as np

from torcs_bridge import paths
from torcs_bridge.protocol import CORE_LEN

TARGET = "woa_torcs_step"
STATUS = {"ok": 0, "done": 1, "pending": 2, "over": 3, "undecoded": 4, "not_ready": 5}
_lock = threading.Lock()
_lib: ctypes.CDLL | None = None
_load_error: str | None = None


def _declare(lib: ctypes.CDLL) -> None:
    i64, i32, dbl = ctypes.c_int64, ctypes.c_int, ctypes.c_double
    p_d, p_c = ctypes.POINTER(ctypes.c_double), ctypes.c_char_p
    sig = {
        "woa_bridge_new": (i64, [i32]),
        "woa_bridge_free": (None, [i64]),
        "woa_bridge_configure": (i32, [i64, p_d, p_d, p_d, p_d, dbl, dbl, i64]),
        "woa_bridge_set_slot": (i32, [i64, i32, i32, p_d, i32, i32, i32]),
        "woa_bridge_get_slot": (i32, [i64, i32, p_d, ctypes.POINTER(i32), ctypes.POINTER(i32),
                                      ctypes.POINTER(i32)]),
        "woa_bridge_history": (i64, [i64, i32, ctypes.c_void_p, i64]),
        "woa_bridge_set_history": (i32, [i64, i32, p_c, i64]),
        "woa_bridge_raw": (i64, [i64, i32, ctypes.c_void_p, i64]),
        "woa_decode_core": (i32, [p_c, i64, p_d]),
        "woa_encode_action": (i32, [dbl, dbl, dbl, i32, ctypes.c_void_p, i32]),
    }
    for name, (res, args) in sig.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args


def library() -> ctypes.CDLL | None:
    """The loaded native library with its FFI target registered, or None (see load_error)."""
    global _lib, _load_error
    with _lock:
        if _lib is None and _load_error is None:
            path = paths.native_lib()
            if path is None:
                _load_error = ("not built for these sources and this JAX: run python -m "
                               "torcs_bridge.install")
            else:
                try:
                    lib = ctypes.CDLL(str(path))
                    _declare(lib)
                    jax.ffi.register_ffi_target(TARGET, jax.ffi.pycapsule(lib.WoaTorcsStep),
                                                platform="cpu")
                    _lib = lib
                except (OSError, AttributeError, ValueError) as e:
                    _load_error = f"cannot load {path}: {e}"
        return _lib


def available() -> bool:
    """True when the native step is built and loads."""
    return library() is not None


def load_error() -> str | None:
    """Why the native step is unavailable (None when it is available)."""
    library()
    return _load_error


def _need() -> ctypes.CDLL:
    lib = library()
    if lib is None:
        raise RuntimeError(f"the native TORCS step is unavailable: {_load_error}")
    return lib


def _doubles(values: object) -> ctypes.Array:
    arr = [float(v) for v in values]  # type: ignore[attr-defined]
    return (ctypes.c_double * len(arr))(*arr)


class Bridge:
    """One pool's car slots on the C++ side (the handle is the FFI call's attribute)."""

    def __init__(self, n: int) -> None:
        self.lib = _need()
        self.handle = int(self.lib.woa_bridge_new(n))

    def configure(self, rules: tuple[float, float, float, float, bool], low: object,
                  high: object, gear_up: tuple[float, ...], gear_margin: float, wait_s: float,
                  config: int) -> None:
        """Episode rules (max_steps, min_progress_kmh, no_progress_steps, max_timeouts,
        offroad_ends: the fields of sim_track.rules.EpisodeRules the step applies), action
        bounds, gear thresholds and the gearbox's hysteresis (``sim_track.gearbox``), how
        long a step waits before leaving a car to Python, and the id of the (track, rules)
        of the reset (``config_id``); a step with another id leaves the whole step to
        Python, which raises the mismatch."""
        self.lib.woa_bridge_configure(self.handle, _doubles(rules), _doubles(low),
                                      _doubles(high), _doubles(gear_up), float(gear_margin),
                                      float(wait_s), int(config))

    def set_slot(self, i: int, fd: int, core: list[float] | None, t: int = 0,
                 no_progress: int = 0, gear: int = 1) -> None:
        """Car i's socket (-1: no live episode), last core values, counters and the gear
        last requested."""
        c = _doubles(core) if core is not None else None
        self.lib.woa_bridge_set_slot(self.handle, i, fd, c, t, no_progress, gear)

    def get_slot(self, i: int) -> tuple[list[float], int, int, int]:
        """Car i's (core values, t, no_progress, gear) as the native steps left them."""
        core = (ctypes.c_double * CORE_LEN)()
        t, npr, gear = ctypes.c_int(), ctypes.c_int(), ctypes.c_int()
        self.lib.woa_bridge_get_slot(self.handle, i, core, ctypes.byref(t), ctypes.byref(npr),
                                     ctypes.byref(gear))
        return list(core), t.value, npr.value, gear.value

    def _bytes(self, fn: object, i: int) -> bytes:
        size = fn(self.handle, i, None, 0)  # type: ignore[operator]
        buf = ctypes.create_string_buffer(max(size, 1))
        fn(self.handle, i, buf, size)  # type: ignore[operator]
        return buf.raw[:size]

    def history(self, i: int) -> list[bytes]:
        """The action datagrams car i was sent this episode."""
        joined = self._bytes(self.lib.woa_bridge_history, i)
        return joined.split(b"\n") if joined else []

    def set_history(self, i: int, history: list[bytes]) -> None:
        """Replace car i's action history."""
        joined = b"\n".join(history)
        self.lib.woa_bridge_set_history(self.handle, i, joined, len(joined))

    def raw(self, i: int) -> bytes:
        """The datagram that car i's last step left to Python (status "undecoded")."""
        return self._bytes(self.lib.woa_bridge_raw, i)

    def close(self) -> None:
        """Free the C++ side (steps with this handle then fail)."""
        if self.handle >= 0:
            self.lib.woa_bridge_free(self.handle)
            self.handle = -1


def decode_core(data: bytes) -> list[float] | None:
    """The C++ decoder: protocol.decode_core's values, or None where it leaves it to Python."""
    out = (ctypes.c_double * CORE_LEN)()
    return list(out) if _need().woa_decode_core(data, len(data), out) else None


def encode_action(steer: float, accel: float, brake: float, gear: int) -> bytes:
    """The C++ action encoder (tests compare it with protocol.encode_action)."""
    buf = ctypes.create_string_buffer(256)
    n = _need().woa_encode_action(steer, accel, brake, gear, buf, 256)
    return buf.raw[:n]


@functools.cache
def _call(n: int, width: int):
    return jax.ffi.ffi_call(
        TARGET, (jax.ShapeDtypeStruct((n, width), jnp.float32),
                 jax.ShapeDtypeStruct((n,), jnp.int32)),
        has_side_effect=True)


def config_id(track: str, rules: object) -> int:
    """A stable id of a (track, episode rules) pair, checked by every native step.

    It hashes the repr of the rules, i.e. every field of sim_track.rules.EpisodeRules
    (offroad_ends and barrier_track_pos included), so rules differing in any field differ.
    """
    return zlib.crc32(repr((track, rules)).encode()) & 0x7FFFFFFF


def step(handle: int, config: int, width: int, actions: jax.Array, dep: jax.Array
         ) -> tuple[jax.Array, jax.Array]:
    """One native step of a pool's N cars: (rows f32[N, width], status i32[N]).

    ``dep`` (any i32 value computed from the previous step's results) orders the call after
    them, as the ordered host calls are ordered by their token.
    """
    _need()
    n = actions.shape[0]
    return _call(n, width)(jnp.asarray(actions, jnp.float32),
                                   jnp.asarray(dep, jnp.int32), handle=np.int64(handle),
                                   config=np.int64(config))

