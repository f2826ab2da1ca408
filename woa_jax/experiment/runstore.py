"""The run directory: its file names, atomic writes (the library's
`woa_jax.checkpoint.atomic_write_bytes`: temp file, fsync, rename, fsync of the folder), npz
and JSON I/O, training ids, and creating or checking a run dir.

A reader never sees a half-written file, so a run killed at any moment (SIGKILL) leaves
either the old or the new version of each file.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.config import HP_NAMES
from ddpg_jax.train import key_data
from woa_jax.checkpoint import atomic_write_bytes
from woa_jax.experiment import config as cfgmod
from woa_jax.experiment.config import ExperimentConfig

CONFIG_FILE = "config.toml"
SEARCH_FILE = "search.json"
FINAL_FILE = "final.json"
AGENTS_FILE = "agents.agent.msgpack"  # under final/: ddpg_jax.checkpoint.save_agent
RESULT_FILE = "result.json"
TIMING_FILE = "timing.json"
RESULTS_FILE = "results.npz"  # in a training's work dir: the training is done
STATE_FILE = "state.msgpack"  # in a training's work dir: its last checkpoint


def strict(obj: Any) -> Any:
    """`obj` with NumPy values as Python ones, tuples as lists and NaN/inf floats as None."""
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [strict(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict(obj.tolist())
    if isinstance(obj, np.generic):
        return strict(obj.item())
    if hasattr(obj, "__array__"):  # a JAX array
        return strict(np.asarray(obj).tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def json_text(obj: Any, indent: int | None = 1) -> str:
    """Strict JSON of `obj` (see `strict`: NaN and inf become null); never NaN or Infinity."""
    return json.dumps(strict(obj), indent=indent, allow_nan=False)


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Strict JSON (`json_text`: NumPy arrays as lists, NaN/inf as null) written atomically."""
    atomic_write_bytes(path, json_text(obj).encode())


def read_json(path: str | os.PathLike) -> Any:
    """Load a JSON file (null stays None; `records` restores the NaN of its numbers)."""
    return json.loads(Path(path).read_text())


def npz_bytes(d: dict[str, Any]) -> bytes:
    """A dict of arrays as .npz bytes (uncompressed, no pickles; `save_npz` writes them)."""
    buf = io.BytesIO()
    np.savez(buf, **{k: np.asarray(v) for k, v in d.items()})
    return buf.getvalue()


def save_npz(path: str | os.PathLike, d: dict[str, Any]) -> None:
    """Write a dict of arrays as .npz atomically: the experiment's one npz writer (a
    training's results, the ray executor's chunks); `load_npz` reads them back."""
    atomic_write_bytes(path, npz_bytes(d))


def load_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a dict of arrays from .npz (no pickles), fully into memory (the file is closed)."""
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def key_bytes(key: Any) -> bytes:
    """The raw bits of a PRNG key (typed or raw uint32; `ddpg_jax.train.key_data`)."""
    return np.asarray(key_data(key)).tobytes()


def eval_id(key: Any, values: dict[str, np.ndarray]) -> str:
    """A stable id of one population training: hash of its key and hyperparameters."""
    h = hashlib.sha256(key_bytes(key))
    for n in HP_NAMES:
        h.update(n.encode())
        h.update(np.ascontiguousarray(values[n]).tobytes())
    return h.hexdigest()[:16]


def default_run_dir(cfg: ExperimentConfig) -> Path:
    """runs/<preset>-<YYYYmmdd-HHMMSS>."""
    return Path("runs") / f"{cfg.preset}-{time.strftime('%Y%m%d-%H%M%S')}"


def check_writable(run_dir: Path, option: str = "run_dir") -> None:
    """Create run_dir and write (then remove) a probe file in it, or raise ConfigError
    naming `option`."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(run_dir / ".write_test", b"ok")
        (run_dir / ".write_test").unlink()
    except OSError as err:
        raise cfgmod.ConfigError(f"option {option!r}: cannot write to {str(run_dir)!r} "
                                 f"({err.strerror}); allowed: a writable directory (a "
                                 "read-only run can be copied and the copy resumed)") from err


def prepare_run_dir(run_dir: Path, cfg: ExperimentConfig, resume: bool) -> None:
    """Create run_dir and write cfg's config.toml, or (resume) check it against cfg; either
    way check first that run_dir can be written.

    Raises:
      ConfigError: unwritable run dir, a non-empty dir without resume, or a resume whose
        config differs (naming the differing keys).
    """
    stored = run_dir / CONFIG_FILE
    if resume:
        if not stored.exists():
            raise cfgmod.ConfigError(f"option 'resume': {str(run_dir)!r} holds no "
                                     f"{CONFIG_FILE}; allowed: a run directory of this tool")
        old = cfgmod.load_toml(stored)
        d = cfgmod.diff(old, cfg.to_dict())
        if d:
            detail = "; ".join(f"{k}: stored {old.get(k)!r}, now {cfg.to_dict().get(k)!r}"
                               for k in d)
            raise cfgmod.ConfigError(f"option 'resume': the config differs from the stored "
                                     f"run's in {', '.join(d)} ({detail}); refusing to resume")
        check_writable(run_dir, "resume")  # before anything starts, not at its first write
        return
    if run_dir.exists() and any(run_dir.iterdir()):
        raise cfgmod.ConfigError(
            f"option 'run_dir': {str(run_dir)!r} exists and is not empty; allowed: a new or "
            f"empty directory, or resume it with --resume {run_dir}")
    check_writable(run_dir)
    atomic_write_bytes(stored, cfgmod.toml_text(cfg).encode())
