"""The runtime choices of the application root, resolved once into config fields: the
platform JAX computes on, the deterministic CPU flag, the lane group, the TORCS step mode
and JAX's persistent compilation cache (`resolve`); plus the machine and versions for the
report. This module (with `cli` and `woa_jax.run`) is the only one of the application that
reads environment variables or sets JAX's global config."""

from __future__ import annotations

import os
import platform
import subprocess
import sys
import warnings
from pathlib import Path

import flax
import jax
import numpy as np
import optax

from torcs_bridge.batch_env import default_step_mode
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment.config import ConfigError, ExperimentConfig

DETERMINISTIC_CPU_FLAG = "--xla_cpu_multi_thread_eigen=false"
_EIGEN = "--xla_cpu_multi_thread_eigen"
STEP_MODE_ENV = "WOA_TORCS_HOST_CALL"  # the default of torcs_step_mode, read only here
COMPILE_CACHE_ENV = "WOA_JAX_COMPILE_CACHE"
_OFF = ("off", "none", "0", "")


def deterministic_cpu() -> None:
    """Single-threaded Eigen matmuls on the CPU: multi-threaded ones may round differently
    from one process to the next, which would break bitwise resume. Must run before JAX
    initialises its backend; a user's own setting of the flag in XLA_FLAGS wins (for the
    benchmarks; the experiment's `resolve` sets what its config asks for)."""
    if _EIGEN not in os.environ.get("XLA_FLAGS", ""):
        _set_deterministic(True)


def backend_started() -> bool:
    """Whether JAX has initialised its backends in this process (XLA_FLAGS are read then)."""
    from jax._src import xla_bridge

    started = getattr(xla_bridge, "backends_are_initialized", None)
    return started() if started is not None else bool(getattr(xla_bridge, "_backends", True))


def deterministic_in_effect() -> bool:
    """Whether XLA_FLAGS asks for single-threaded Eigen (its last setting of the flag)."""
    value = ""
    for tok in os.environ.get("XLA_FLAGS", "").split():
        if tok.startswith(_EIGEN):
            value = tok.partition("=")[2].lower()
    return value in ("false", "0")


def _xla_flags(deterministic: bool) -> str:
    """This process's XLA_FLAGS with the Eigen threading flag set for ``deterministic``."""
    toks = [t for t in os.environ.get("XLA_FLAGS", "").split() if not t.startswith(_EIGEN)]
    return " ".join([*toks, DETERMINISTIC_CPU_FLAG] if deterministic else toks)


def _set_deterministic(on: bool) -> None:
    os.environ["XLA_FLAGS"] = _xla_flags(on)


def _resolve_deterministic(want: bool, recorded: bool) -> bool:
    if deterministic_in_effect() == want:
        return want
    if not backend_started():
        _set_deterministic(want)
        return want
    have = deterministic_in_effect()
    why = (f"JAX's backend already runs in this process {'with' if have else 'without'} the "
           f"deterministic CPU flag ({DETERMINISTIC_CPU_FLAG}), so it cannot be "
           f"{'removed' if have else 'applied'} any more")
    fix = ("call woa_jax.experiment.runtime.deterministic_cpu() before the first JAX "
           "computation (a notebook's first cell) or restart the kernel" if want else
           "remove it from XLA_FLAGS before starting")
    if recorded:
        raise ConfigError(f"option 'deterministic': the run computes with deterministic="
                          f"{str(want).lower()}, but {why}; {fix}")
    warnings.warn(f"woa_jax.experiment: {why}: this run computes with deterministic="
                  f"{str(have).lower()} (recorded in config.toml), not as python -m "
                  f"woa_jax.run does; to compute as the command line, {fix}",
                  RuntimeWarning, stacklevel=3)
    return have


def default_compile_cache() -> str:
    """The command line's compile cache: $WOA_JAX_COMPILE_CACHE or ~/.cache/woa_jax/xla."""
    return os.environ.get(COMPILE_CACHE_ENV) or str(Path.home() / ".cache" / "woa_jax" / "xla")


def enable_compile_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache (later runs skip most compile time).

    Args:
      path: cache dir; None: `default_compile_cache()`; "off": disabled.
    Returns:
      The dir used, or None when disabled. Results do not depend on it.
    """
    path = default_compile_cache() if path is None else path
    if path.lower() in _OFF:
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    return path


def uses_torcs(cfg: ExperimentConfig) -> bool:
    """Whether the run steps real TORCS (training or validation)."""
    return "torcs" in (cfg.backend, cfg.resolved_validate_backend)


def _check_platform(wanted: str) -> str:
    here = jax.default_backend()  # starts JAX's backend
    if wanted and wanted != here:
        raise ConfigError(f"option 'platform': the run computes on {wanted!r}, but JAX runs "
                          f"on {here!r} in this process (numerics differ between platforms); "
                          f"allowed: {here!r}, or choose the platform with "
                          f"JAX_PLATFORMS={wanted} before starting")
    return here


def resolve(cfg: ExperimentConfig) -> ExperimentConfig:
    """`cfg` with every runtime choice resolved into its fields and applied to this process.

    The deterministic CPU flag is set in (or, for deterministic=False, removed from)
    XLA_FLAGS while JAX's backend has not started; ``platform`` becomes the one JAX runs on,
    lane_group 0 (auto) a number, torcs_step_mode "" the mode this machine runs (a TORCS
    run only), and a compile_cache dir is switched on. A resolved config (platform set: a
    stored run's, a Ray worker's) resolves to itself or is refused. Resolving is idempotent;
    the experiment's entry points (the command line, `Experiment`, `Engine`) all do it.

    Raises:
      ConfigError: naming the option, for a resolved config this process cannot compute as
        recorded (another platform, the flag no longer settable), or a bad step mode.
    """
    recorded = bool(cfg.platform)
    if backend_started():
        _check_platform(cfg.platform)
    det = _resolve_deterministic(cfg.deterministic, recorded)  # before JAX's backend starts
    if cfg.compile_cache.lower() not in _OFF:
        enable_compile_cache(cfg.compile_cache)
    here = _check_platform(cfg.platform)
    step = cfg.torcs_step_mode
    if not step and uses_torcs(cfg):
        step = os.environ.get(STEP_MODE_ENV) or default_step_mode()
    out = cfg.replace(platform=here, deterministic=det, torcs_step_mode=step,
                      lane_group=cfg.lane_group or cfgmod.auto_lane_group(cfg.backend, here))
    if out != cfg:
        cfgmod.validate(out)
    return out


def worker_env(cfg: ExperimentConfig) -> dict[str, str]:
    """Environment variables a Ray worker needs to compute as `cfg` says (XLA_FLAGS with or
    without the deterministic flag; JAX_PLATFORMS and JAX_ENABLE_X64 as set here); the
    worker resolves the same config and refuses what it cannot match."""
    env = {"XLA_FLAGS": _xla_flags(cfg.deterministic)}
    for k in ("JAX_PLATFORMS", "JAX_ENABLE_X64"):
        if k in os.environ:
            env[k] = os.environ[k]
    return env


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
