"""Atomic per-iteration checkpoints of a WOA run: settings JSON + msgpack state and history.

Layout of a run directory:
- `woa_settings.json`: the run's settings (written once; a resume must match it exactly);
- `woa_checkpoint.msgpack`: `{"state": WOAState as a state dict, "history": {...}}` after the
  last completed iteration, rewritten every iteration as temp file + fsync + `os.replace`,
  so a kill at any moment leaves either the previous or the new checkpoint, never a torn one.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
from flax import serialization

SETTINGS_FILE = "woa_settings.json"
CHECKPOINT_FILE = "woa_checkpoint.msgpack"


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically (temp file in the same folder, fsync, os.replace)."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp.{os.getpid()}")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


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
