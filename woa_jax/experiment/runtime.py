"""The process-wide runtime choices of the application root: the deterministic CPU flag,
JAX's persistent compilation cache, and the machine and versions for the report."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
from pathlib import Path

import flax
import jax
import numpy as np
import optax

DETERMINISTIC_CPU_FLAG = "--xla_cpu_multi_thread_eigen=false"


def deterministic_cpu() -> None:
    """Single-threaded Eigen matmuls on the CPU: multi-threaded ones may round differently
    from one process to the next, which would break bitwise resume. Must run before JAX
    initialises its backend; a user's own setting of the flag in XLA_FLAGS wins."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {DETERMINISTIC_CPU_FLAG}".strip()


def enable_compile_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache (later runs skip most compile time).

    Args:
      path: cache dir; None: $WOA_JAX_COMPILE_CACHE or ~/.cache/woa_jax/xla; "off": disabled.
    Returns:
      The dir used, or None when disabled. Results do not depend on it.
    """
    path = path or os.environ.get("WOA_JAX_COMPILE_CACHE") or str(
        Path.home() / ".cache" / "woa_jax" / "xla")
    if path.lower() in ("off", "none", "0", ""):
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def loadavg() -> str:
    """The 1/5/15-minute load averages, or "" where the OS has none."""
    try:
        return "{:.2f} {:.2f} {:.2f}".format(*os.getloadavg())
    except OSError:
        return ""


def machine_info() -> dict[str, str]:
    """Versions and machine for the report."""
    try:
        here = Path(__file__).parent
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                                text=True, timeout=5, cwd=here).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5, cwd=here).stdout
        if commit and dirty.strip():
            commit += " (with uncommitted changes)"
    except Exception:  # noqa: BLE001
        commit = ""
    load = loadavg()
    return {
        "python": sys.version.split()[0], "jax": jax.__version__, "flax": flax.__version__,
        "optax": optax.__version__, "numpy": np.__version__,
        "jax devices": ", ".join(str(d) for d in jax.devices()),
        "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
        "cpu count": str(os.cpu_count()), "load average at start (1/5/15 min)": load,
        "git commit": commit or "unknown",
        "XLA_FLAGS": os.environ.get("XLA_FLAGS", ""),
    }
