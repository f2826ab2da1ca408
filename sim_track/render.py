"""Render a track's road edges and a driven trajectory coloured by speed to a PNG (matplotlib's
object API: importing this module leaves the user's backend alone)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from sim_track.tracks import Track


def track_outline(track: Track, per_segment: int = 4) -> tuple[np.ndarray, np.ndarray,
                                                                 np.ndarray]:
    """Centreline, left edge and right edge as [M, 2] NumPy polylines (closed)."""
    n = int(track.n_seg)
    x, y, h, k = (np.asarray(a, np.float64)[:n] for a in
                  (track.x, track.y, track.heading, track.curvature))
    length = np.asarray(track.seg_len, np.float64)[:n]
    hl = np.asarray(track.half_width_left, np.float64)[:n]
    hr = np.asarray(track.half_width_right, np.float64)[:n]
    frac = np.arange(per_segment) / per_segment
    u = length[:, None] * frac[None, :]
    kk = np.where(k == 0.0, 1.0, k)[:, None]
    hh = h[:, None] + k[:, None] * u
    straight = (k == 0.0)[:, None]
    px = np.where(straight, x[:, None] + u * np.cos(h)[:, None],
                  x[:, None] + (np.sin(hh) - np.sin(h)[:, None]) / kk)
    py = np.where(straight, y[:, None] + u * np.sin(h)[:, None],
                  y[:, None] - (np.cos(hh) - np.cos(h)[:, None]) / kk)
    nx, ny = -np.sin(hh), np.cos(hh)
    wl, wr = np.repeat(hl[:, None], per_segment, 1), np.repeat(hr[:, None], per_segment, 1)
    centre = np.stack([px.ravel(), py.ravel()], 1)
    left = np.stack([(px + wl * nx).ravel(), (py + wl * ny).ravel()], 1)
    right = np.stack([(px - wr * nx).ravel(), (py - wr * ny).ravel()], 1)
    close = lambda a: np.vstack([a, a[:1]])  # noqa: E731
    return close(centre), close(left), close(right)


def render(track: Track, path: str | Path, trajectory: Any = None, speed_kmh: Any = None,
           title: str | None = None, dpi: int = 120) -> Path:
    """Draw the road edges (and a trajectory [T, 2] coloured by ``speed_kmh`` [T]) to PNG.

    Args:
      track: an unstacked :class:`Track`.
      path: the PNG file to write.
      trajectory: optional car positions (m), e.g. ``state.car.x, state.car.y`` stacked.
      speed_kmh: optional speeds for the colour scale (defaults to one colour).
    Returns:
      The path written.
    """
    _, left, right = track_outline(track)
    fig = Figure(figsize=(8, 8))
    ax = fig.subplots()
    ax.plot(left[:, 0], left[:, 1], color="0.3", lw=0.8)
    ax.plot(right[:, 0], right[:, 1], color="0.3", lw=0.8)
    ax.plot(*left[0], "k|", ms=12)
    if trajectory is not None:
        pts = np.asarray(trajectory, np.float64).reshape(-1, 2)
        segs = np.stack([pts[:-1], pts[1:]], 1)
        if speed_kmh is None:
            ax.plot(pts[:, 0], pts[:, 1], color="tab:red", lw=1.2)
        else:
            sp = np.asarray(speed_kmh, np.float64).reshape(-1)[: len(segs)]
            lc = LineCollection(segs, cmap="viridis", linewidths=1.5)
            lc.set_array(sp)
            ax.add_collection(lc)
            fig.colorbar(lc, ax=ax, shrink=0.7, label="speed (km/h)")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path
