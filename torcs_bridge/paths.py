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
LOCK_DIR_ENV = "WOA_TORCS_LOCK_DIR"
NATIVE_SRC = Path(__file__).resolve().parent / "native"
NATIVE_LIB = "libwoa_step.so"


def cache_dir() -> Path:
    """The install cache: $WOA_TORCS_CACHE, else ~/.cache/woa-jax/torcs."""
    env = os.environ.get(CACHE_ENV)
    return Path(env).expanduser() if env else Path.home() / ".cache" / "woa-jax" / "torcs"


def lock_dir_path() -> Path:
    """The shared dir of UDP port lock files: $WOA_TORCS_LOCK_DIR, else
    /tmp/woa-jax-torcs-locks (one per machine, so every run's TORCS ports stay apart)."""
    return Path(os.environ.get(LOCK_DIR_ENV, "/tmp/woa-jax-torcs-locks"))


def child_env() -> dict[str, str]:
    """The environment a TORCS child process starts from: this process's, without DISPLAY
    (headless) and without any WOA_SCR_ variable (the launcher sets its own)."""
    return {k: v for k, v in os.environ.items()
            if not k.startswith("WOA_SCR_") and k != "DISPLAY"}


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


def robot_source_hash() -> str:
    """Hash of the robot's sources and build file (install rebuilds when it changes)."""
    h = hashlib.sha256()
    for f in sorted(ROBOT_SRC.glob("*")):
        if f.is_file() and f.suffix in (".cpp", ".h", "") and f.name != "COPYING":
            h.update(f.name.encode() + f.read_bytes())
    return h.hexdigest()[:16]


def robot_so() -> Path:
    """The installed robot module, as TORCS loads it."""
    return private_libdir() / "drivers" / ROBOT_NAME / f"{ROBOT_NAME}.so"


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def install_problem() -> str | None:
    """Why TORCS and the robot are not usable as installed (None when they are): TORCS
    missing, no verified install record, a robot built from other sources than these (its
    protocol may differ), or an installed file missing or not the verified build (its
    SHA-256 differs from install.json's)."""
    if not TORCS_BIN.exists():
        return f"TORCS is not installed ({TORCS_BIN} missing)"
    stamp = read_stamp()
    if stamp is None or stamp.get("verified") is not True:
        return f"the {ROBOT_NAME} robot is not installed/verified ({stamp_path()})"
    if stamp.get("source_hash") != robot_source_hash():
        return (f"the installed robot was built from other sources (hash "
                f"{stamp.get('source_hash')}, these are {robot_source_hash()})")
    files = {"robot": (robot_so(), stamp.get("robot_sha256"))}
    if stamp.get("native_lib"):
        files["native step"] = (Path(stamp["native_lib"]), stamp.get("native_sha256"))
    for what, (path, want) in files.items():
        if want is None:
            return f"{stamp_path()} records no {what} hash (an older install)"
        if not path.exists():
            return f"the installed {what} {path} is missing"
        if file_sha256(path) != want:
            return f"the installed {what} {path} is not the verified build (SHA-256 differs)"
    return None


def installed() -> bool:
    """True when TORCS is present and the robot was built, installed and verified, and the
    installed files are those verified (install_problem)."""
    return install_problem() is None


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
