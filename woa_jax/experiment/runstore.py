"""The run directory's files, written atomically: temp file, fsync, rename.

A reader never sees a half-written file, so a run killed at any moment (SIGKILL) leaves
either the old or the new version of each file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write `data` to `path` atomically (same-directory temp file + os.replace)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.fchmod(fd, 0o644)  # mkstemp makes 0600; run dirs are meant to be shared and read
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, tuple):
        return list(o)
    raise TypeError(f"not JSON-serialisable: {type(o)}")


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """JSON (NumPy arrays as lists; NaN/inf as JSON's NaN/Infinity) written atomically."""
    atomic_write_bytes(path, json.dumps(obj, indent=1, default=_default).encode())


def read_json(path: str | os.PathLike) -> Any:
    """Load a JSON file."""
    return json.loads(Path(path).read_text())
