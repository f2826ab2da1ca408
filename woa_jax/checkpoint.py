"""Atomic per-iteration checkpoints of a WOA run: settings JSON + msgpack state and history.

Layout of a run directory:
- `woa_settings.json`: the run's settings (written once; a resume must match it exactly);
- `woa_checkpoint.msgpack`: `{"state": WOAState as a state dict, "history": {...}}` after the
  last completed iteration, rewritten every iteration with `atomic_write_bytes` (temp file,
  fsync, `os.replace`, fsync of the folder), so a kill at any moment leaves either the
  previous or the new checkpoint, never a torn one.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from flax import serialization

SETTINGS_FILE = "woa_settings.json"
CHECKPOINT_FILE = "woa_checkpoint.msgpack"


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically: a reader sees the old file or the new one, never a
    torn one, and after a power cut the rename is on disk too.

    A temp file in the same folder (made with `mkstemp`, mode 0644 so that shared run
    directories stay readable), written, flushed and fsynced, then `os.replace`d over `path`,
    then the folder fsynced (the rename itself is durable). Missing parent folders are made.
    If anything fails before the rename (a full disk, an interrupt), the temp file is removed
    and the old `path` is left as it was; the error propagates, an `OSError` naming `path`
    where it named no file (a full disk fails in write or fsync, which carry no name).
    """
    path = Path(path)
    try:
        _write_and_replace(path, data)
    except OSError as err:
        if err.filename is None:
            raise OSError(err.errno, err.strerror, str(path)) from err
        raise


def _write_and_replace(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:  # closes fd whatever happens next
            os.fchmod(f.fileno(), 0o644)  # mkstemp makes 0600
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    """fsync a folder, so that a rename into it survives a crash (POSIX; a no-op elsewhere)."""
    if os.name != "posix":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def settings_diff(saved: dict, current: dict) -> list[str]:
    """Names of the settings whose values differ between `saved` and `current`."""
    keys = sorted(set(saved) | set(current))
    return [k for k in keys if saved.get(k) != current.get(k)]


def check_or_write_settings(run_dir: Path, settings: dict) -> None:
    """Write the settings of a new run, or check them against the saved ones.

    Raises:
        ValueError: the run directory holds a run with other settings (naming each one).
    """
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / SETTINGS_FILE
    current = json.loads(json.dumps(settings))
    if path.exists():
        saved = json.loads(path.read_text())
        diff = settings_diff(saved, current)
        if diff:
            details = "; ".join(
                f"{k}: saved {saved.get(k)!r}, now {current.get(k)!r}" for k in diff
            )
            raise ValueError(
                f"refusing to resume {run_dir}: settings differ ({details}); "
                "use another run_dir or the same settings"
            )
        return
    atomic_write_bytes(path, (json.dumps(current, indent=2, sort_keys=True) + "\n").encode())


def save(run_dir: Path, state_dict: dict, history: dict[str, np.ndarray]) -> None:
    """Atomically write the state (a flax state dict) and the history so far."""
    payload = {"state": state_dict, "history": {k: np.asarray(v) for k, v in history.items()}}
    atomic_write_bytes(Path(run_dir) / CHECKPOINT_FILE, serialization.msgpack_serialize(payload))


def load(run_dir: Path) -> dict[str, Any] | None:
    """The last checkpoint `{"state": ..., "history": ...}`, or None when there is none."""
    path = Path(run_dir) / CHECKPOINT_FILE
    if not path.exists():
        return None
    return serialization.msgpack_restore(path.read_bytes())
