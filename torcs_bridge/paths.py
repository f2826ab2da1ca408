"""Where TORCS, the robot build and the per-run scratch files live (no side effects)."""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

SYSTEM_LIBDIR = Path("/usr/lib/x86_64-linux-gnu/torcs")
TORCS_BIN = SYSTEM_LIBDIR / "torcs-bin"
DATADIR = Path("/usr/share/games/torcs")
ROBOT_NAME = "woa_scr"
ROBOT_SRC = Path(__file__).resolve().parent / "robot"
CACHE_ENV = "WOA_TORCS_CACHE"
NATIVE_SRC = Path(__file__).resolve().parent / "native"
NATIVE_LIB = "libwoa_step.so"


def cache_dir() -> Path:
    """The install cache: $WOA_TORCS_CACHE, else ~/.cache/woa-jax/torcs."""
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "woa-jax" / "torcs"


def private_libdir() -> Path:
    """The LIBDIR passed to torcs-bin -L: the system one mirrored, plus our robot."""
    return cache_dir() / "libdir"


def stamp_path() -> Path:
    """The JSON record written by a successful install."""
    return cache_dir() / "install.json"


def read_stamp() -> dict | None:
    """The install record, or None when the install has not completed."""
    try:
        return json.loads(stamp_path().read_text())
    except (OSError, ValueError):
        return None


def installed() -> bool:
    """True when TORCS is present and the robot was built, installed and verified."""
    stamp = read_stamp()
    return (
        TORCS_BIN.exists()
        and stamp is not None
        and stamp.get("verified") is True
        and (private_libdir() / "drivers" / ROBOT_NAME / f"{ROBOT_NAME}.so").exists()
    )


def track_categories() -> dict[str, str]:
    """Installed tracks as {name: category}, e.g. {"aalborg": "road", ...}."""
    out: dict[str, str] = {}
    root = DATADIR / "tracks"
    if root.is_dir():
        for cat in sorted(root.iterdir()):
            for trk in sorted(cat.iterdir()) if cat.is_dir() else []:
                if (trk / f"{trk.name}.xml").exists():
                    out[trk.name] = cat.name
    return out


def native_hash() -> str:
    """Hash of the native step's sources, build file and the JAX version (its FFI headers)."""
    from importlib.metadata import version

    h = hashlib.sha256(version("jax").encode())
    for f in sorted(NATIVE_SRC.glob("*")):
        if f.is_file():
            h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:16]


def native_lib() -> Path | None:
    """The native env step built by torcs_bridge.install from these sources for this JAX,
    or None."""
    stamp = read_stamp()
    if not stamp or not stamp.get("native_lib") or stamp.get("native_hash") != native_hash():
        return None
    lib = Path(stamp["native_lib"])
    return lib if lib.exists() else None
