"""Splitting a population into chunks of whales and merging their results (pure helpers)."""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from woa_jax.experiment.executors.base import ExecutorError


def chunk_slices(n: int, chunk_size: int) -> list[slice]:
    """Contiguous whale slices of at most chunk_size whales (the last one may be shorter)."""
    if chunk_size < 1:
        raise ExecutorError(f"option 'chunk_size': must be >= 1, got {chunk_size}")
    return [slice(i, min(i + chunk_size, n)) for i in range(0, n, chunk_size)]


def balanced_chunk_size(n: int, workers: int, lane_group: int | None = None) -> int:
    """One chunk per worker (ceil(n / workers)), rounded up to a whole number of lane groups."""
    size = max(1, math.ceil(n / max(int(workers), 1)))
    return size if lane_group is None else math.ceil(size / lane_group) * lane_group


def bitwise_chunking(n: int, slices: list[slice], lane_group: int | None) -> bool:
    """True when chunking n whales into `slices` is bitwise the local executor.

    With lane groups of k a whale's numerics depend only on its group, so any chunks that
    start at multiples of k qualify; without groups only one chunk of all n does.
    """
    if len(slices) == 1 and slices[0].stop - slices[0].start == n:
        return True
    return lane_group is not None and all(sl.start % lane_group == 0 for sl in slices)


def take(values: Mapping[str, Any], sl: slice) -> dict[str, np.ndarray]:
    """The whales `sl` of a dict of per-whale arrays."""
    return {k: np.asarray(v)[sl] for k, v in values.items()}


def merge_results(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Concatenate per-chunk results (whale axis first) in chunk order."""
    keys = list(parts[0])
    for p in parts[1:]:
        if list(p) != keys:
            raise ValueError(f"chunk results differ in their fields: {list(p)} vs {keys}")
    return {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in keys}


def chunk_file(work_dir: Path, sl: slice) -> Path:
    """Where a finished chunk's results are kept (whales start..stop-1)."""
    return work_dir / f"chunk_{sl.start:04d}-{sl.stop:04d}.npz"
