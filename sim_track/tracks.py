"""Tracks as JAX pytrees: centreline sub-segments plus the road-edge primitives the rays hit.

``load_track("aalborg" | "alpine-1" | path/to/track.xml)`` gives a :class:`Track`; the two
shipped tracks load from ``sim_track/data/*.npz`` (made by ``python -m sim_track.make_data``)
and need no TORCS. ``stack_tracks([...])`` pads tracks of different sizes to one shape and
stacks them, so one jitted program can ``vmap`` over tracks.

Road edges (for the rangefinders) are built from the sub-segments: runs of consecutive
sub-segments are merged greedily into one primitive, a straight line (straights of one
heading) or a circular arc (through the edge's start, middle and end, turning at most 90
degrees), as long as it fits both edges within ``EDGE_TOL_M`` (3 mm) at every sub-segment
end and middle. Constant-radius curves merge exactly; spirals (``end radius``) merge into
a few arcs. Each primitive reaches ``EDGE_OVERLAP_M`` past both ends, so that float32
round-off in the ray tests opens no gap where two primitives meet. For every sub-segment
the track stores the indices of the edge primitives within
``[s - WINDOW_BACK_M, s + WINDOW_AHEAD_M]`` of it (a static-width window, padded by repeating
an entry), so a ray only tests the edges near the car.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from sim_track.trackfile import SubSegments, parse_track

DATA_DIR = Path(__file__).parent / "data"
TORCS_TRACKS = Path("/usr/share/games/torcs/tracks")
SHIPPED = ("aalborg", "alpine-1")
WINDOW_BACK_M = 30.0
WINDOW_AHEAD_M = 220.0
MAX_STEP_M = 2.0  # the farthest a car moves in one 20 ms step (360 km/h)
MAX_ARC_SWEEP = np.pi / 2
EDGE_TOL_M = 0.003
EDGE_OVERLAP_M = 0.05  # each primitive reaches this far past its ends: no float32 gaps
_FAR = 1.0e6


@struct.dataclass
class Track:
    """One track (or, stacked, a leading axis of tracks); every leaf is an array.

    Sub-segment arrays have length ``N`` (padded beyond ``n_seg``); ``x, y`` is the
    centreline start point of each sub-segment, ``heading`` its start heading (rad),
    ``curvature`` signed (1/m, + left), ``s`` the arc length from the start line (m).
    ``half_width_left/right`` are the road half-widths (m; trackPos = +/-1 at the edges);
    ``wall_left/right`` [N, 2] the distance (m) from the centreline to each side's wall at
    the sub-segment's start and end (linear between; ``sim_track.walls``).
    Edge primitives: lines ``line_a`` (start, [L, 2 sides, 2]) and ``line_e`` (vector);
    arcs ``arc_c`` (centre), ``arc_r`` (radius), ``arc_a``/``arc_b`` (start/end radial
    vectors), ``arc_o`` (+1 counter-clockwise, -1 clockwise); both kinds reach
    ``EDGE_OVERLAP_M`` past the primitive's ends. ``line_win``/``arc_win`` [N, W] index the
    primitives near each sub-segment. ``loc_offsets`` [C] are the
    sub-segments (relative to the last one, nearest first) searched to localise the car:
    enough to cover ``MAX_STEP_M`` of travel either way on this track's shortest pieces.
    """

    n_seg: jax.Array
    length: jax.Array
    x: jax.Array
    y: jax.Array
    heading: jax.Array
    curvature: jax.Array
    seg_len: jax.Array
    s: jax.Array
    half_width_left: jax.Array
    half_width_right: jax.Array
    wall_left: jax.Array
    wall_right: jax.Array
    line_a: jax.Array
    line_e: jax.Array
    arc_c: jax.Array
    arc_r: jax.Array
    arc_a: jax.Array
    arc_b: jax.Array
    arc_o: jax.Array
    line_win: jax.Array
    arc_win: jax.Array
    loc_offsets: jax.Array


def _pose(sub: SubSegments, i: int, u: float) -> tuple[float, float, float]:
    """Centreline (x, y, heading) at distance ``u`` into sub-segment ``i`` (float64)."""
    x0, y0, h0, k = sub.x[i], sub.y[i], sub.heading[i], sub.curvature[i]
    if k == 0.0:
        return x0 + u * np.cos(h0), y0 + u * np.sin(h0), h0
    h = h0 + k * u
    return x0 + (np.sin(h) - np.sin(h0)) / k, y0 - (np.cos(h) - np.cos(h0)) / k, h


def _all_edge_points(sub: SubSegments, off: float) -> np.ndarray:
    """Edge points (offset ``off`` to the left) at every sub-segment's start, middle and end:
    [n, 3, 2]."""
    out = np.empty((sub.n, 3, 2))
    for m in range(sub.n):
        for col, u in enumerate((0.0, 0.5 * sub.length[m], sub.length[m])):
            x, y, h = _pose(sub, m, float(u))
            out[m, col] = (x - off * np.sin(h), y + off * np.cos(h))
    return out


def _edge_points(pts: np.ndarray, i: int, j: int) -> np.ndarray:
    """Ordered edge points of sub-segments i..j-1: each start and middle, then the end."""
    return np.concatenate([pts[i:j, :2].reshape(-1, 2), pts[j - 1, 2:]], 0)


def _circle(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float]:
    """Circle through three points: (centre, radius)."""
    a = np.array([[q[0] - p[0], q[1] - p[1]], [r[0] - p[0], r[1] - p[1]]])
    b = 0.5 * np.array([q @ q - p @ p, r @ r - p @ p])
    c = np.linalg.solve(a, b)
    return c, float(np.hypot(*(p - c)))


def _fit(sub: SubSegments, i: int, j: int, edge_pts: tuple[np.ndarray, np.ndarray],
         tol: float):
    """Edge primitive for sub-segments [i, j), or None if its edges deviate more than ``tol``."""
    k = sub.curvature[i:j]
    if np.all(k == 0.0):
        if np.ptp(sub.heading[i:j]) > 1e-9:
            return None
        return ("line",)
    if not (np.all(k > 0.0) or np.all(k < 0.0)):
        return None
    if float(np.sum(np.abs(k) * sub.length[i:j])) > MAX_ARC_SWEEP + 1e-9:
        return None
    sides = []
    for side_pts in edge_pts:
        pts = _edge_points(side_pts, i, j)
        c, r = _circle(pts[0], pts[len(pts) // 2], pts[-1])
        if np.max(np.abs(np.hypot(pts[:, 0] - c[0], pts[:, 1] - c[1]) - r)) > tol:
            return None
        sides.append((c, r, pts[0] - c, pts[-1] - c))
    return ("arc", sides, float(np.sign(k[0])))


def _primitives(sub: SubSegments, hw: float, tol: float) -> list[tuple[int, int, tuple]]:
    """Greedy runs [i, j) of sub-segments whose edges one line or circular arc fits."""
    runs = []
    edge_pts = (_all_edge_points(sub, hw), _all_edge_points(sub, -hw))
    i = 0
    while i < sub.n:
        j, best = i + 1, _fit(sub, i, i + 1, edge_pts, tol=np.inf)
        while j < sub.n:
            f = _fit(sub, i, j + 1, edge_pts, tol)
            if f is None:
                break
            j, best = j + 1, f
        runs.append((i, j, best))
        i = j
    return runs


def _rotate(v: np.ndarray, a: float) -> np.ndarray:
    """Vector ``v`` rotated by ``a`` rad (counter-clockwise)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def _edges(sub: SubSegments, runs: list[tuple[int, int, tuple]], hw: float
           ) -> dict[str, np.ndarray]:
    """Left/right edge geometry of each primitive (float64)."""
    lines, arcs = [], []
    offsets = np.array([hw, -hw])  # left, right
    for i, j, fit in runs:
        h0 = sub.heading[i]
        length = float(sub.length[i:j].sum())
        s0 = float(sub.s[i])
        n0 = np.array([-np.sin(h0), np.cos(h0)])
        p0 = np.array([sub.x[i], sub.y[i]])
        if fit[0] == "line":
            t0 = np.array([np.cos(h0), np.sin(h0)])
            a = p0[None, :] + offsets[:, None] * n0[None, :] - EDGE_OVERLAP_M * t0
            e = (length + 2.0 * EDGE_OVERLAP_M) * t0
            lines.append((s0, length, a, np.repeat(e[None, :], 2, 0)))
        else:
            sides, orient = fit[1], fit[2]
            turn = [orient * EDGE_OVERLAP_M / sd[1] for sd in sides]
            arcs.append((s0, length, np.stack([sd[0] for sd in sides]),
                         np.array([sd[1] for sd in sides]),
                         np.stack([_rotate(sd[2], -da) for sd, da in zip(sides, turn,
                                                                           strict=True)]),
                         np.stack([_rotate(sd[3], da) for sd, da in zip(sides, turn,
                                                                          strict=True)]),
                         orient))
    out: dict[str, np.ndarray] = {}
    if not lines:  # keep shapes non-empty: a degenerate line far away is never hit
        lines.append((0.0, 0.0, np.full((2, 2), _FAR), np.zeros((2, 2))))
    if not arcs:
        arcs.append((0.0, 0.0, np.full((2, 2), _FAR), np.ones(2), np.array([[1.0, 0.0]] * 2),
                     np.array([[1.0, 0.0]] * 2), 1.0))
    out["line_s"] = np.array([ln[0] for ln in lines])
    out["line_len"] = np.array([ln[1] for ln in lines])
    out["line_a"] = np.stack([ln[2] for ln in lines])
    out["line_e"] = np.stack([ln[3] for ln in lines])
    out["arc_s"] = np.array([a[0] for a in arcs])
    out["arc_len"] = np.array([a[1] for a in arcs])
    out["arc_c"] = np.stack([a[2] for a in arcs])
    out["arc_r"] = np.stack([a[3] for a in arcs])
    out["arc_a"] = np.stack([a[4] for a in arcs])
    out["arc_b"] = np.stack([a[5] for a in arcs])
    out["arc_o"] = np.array([a[6] for a in arcs])
    return out


def _windows(sub: SubSegments, prim_s: np.ndarray, prim_len: np.ndarray) -> np.ndarray:
    """For each sub-segment, indices of the primitives overlapping its sensing window."""
    total = sub.total_length
    lo = sub.s - WINDOW_BACK_M
    hi = sub.s + sub.length + WINDOW_AHEAD_M
    rows = []
    for a, b in zip(lo, hi, strict=True):
        hit = []
        for shift in (-total, 0.0, total):
            s0, s1 = prim_s + shift, prim_s + prim_len + shift
            hit.extend(np.nonzero((s1 >= a) & (s0 <= b))[0].tolist())
        rows.append(sorted(set(hit)) or [0])
    width = max(len(r) for r in rows)
    return np.array([r + [r[-1]] * (width - len(r)) for r in rows], dtype=np.int32)


def track_from_subsegments(sub: SubSegments) -> Track:
    """Build the JAX :class:`Track` (float32) from parsed sub-segments."""
    hw = sub.width / 2.0
    runs = _primitives(sub, hw, EDGE_TOL_M)
    e = _edges(sub, runs, hw)
    f32 = lambda a: jnp.asarray(np.asarray(a, dtype=np.float32))  # noqa: E731
    return Track(
        n_seg=jnp.asarray(sub.n, dtype=jnp.int32),
        length=f32(sub.total_length),
        x=f32(sub.x), y=f32(sub.y), heading=f32(sub.heading), curvature=f32(sub.curvature),
        seg_len=f32(sub.length), s=f32(sub.s),
        half_width_left=f32(np.full(sub.n, hw)), half_width_right=f32(np.full(sub.n, hw)),
        wall_left=f32(sub.wall_left), wall_right=f32(sub.wall_right),
        line_a=f32(e["line_a"]), line_e=f32(e["line_e"]),
        arc_c=f32(e["arc_c"]), arc_r=f32(e["arc_r"]), arc_a=f32(e["arc_a"]),
        arc_b=f32(e["arc_b"]), arc_o=f32(e["arc_o"]),
        line_win=jnp.asarray(_windows(sub, e["line_s"], e["line_len"])),
        arc_win=jnp.asarray(_windows(sub, e["arc_s"], e["arc_len"])),
        loc_offsets=jnp.asarray(_loc_offsets(sub)),
    )


def _loc_offsets(sub: SubSegments) -> np.ndarray:
    """Offsets 0, 1, -1, 2, ...: enough sub-segments to cover MAX_STEP_M ahead and behind,
    as projected on the centreline (on a curve's inside edge that is R / (R - w) longer)."""
    inner = np.max(1.0 / np.maximum(1.0 - np.abs(sub.curvature) * sub.width / 2.0, 0.1))
    reach = MAX_STEP_M * inner
    need = 1
    while need < sub.n // 2 and np.min(_run_lengths(sub.length, need)) < reach:
        need += 1
    offs = [0]
    for k in range(1, need + 1):
        offs += [k, -k]
    return np.asarray(offs, dtype=np.int32)


def _run_lengths(length: np.ndarray, k: int) -> np.ndarray:
    """Cyclic sums of k consecutive sub-segment lengths."""
    ext = np.concatenate([length, length[:k]])
    c = np.concatenate([[0.0], np.cumsum(ext)])
    return c[k:k + len(length)] - c[:len(length)]


# ---- shipped data ---------------------------------------------------------------------

_FIELDS = ("x", "y", "heading", "curvature", "length", "s", "segment_id", "wall_left",
           "wall_right")


def save_subsegments(sub: SubSegments, path: Path, provenance: dict) -> None:
    """Write sub-segments and their provenance to a small ``.npz`` file."""
    meta = {"name": sub.name, "category": sub.category, "width": sub.width,
            "segment_names": list(sub.segment_names), "end": [sub.end_x, sub.end_y,
                                                             sub.end_heading], **provenance}
    np.savez_compressed(path, meta=np.array(json.dumps(meta)),
                        **{k: getattr(sub, k) for k in _FIELDS})


def load_subsegments(path: str | Path) -> SubSegments:
    """Read sub-segments from a ``.npz`` written by :func:`save_subsegments`."""
    with np.load(path) as z:
        meta = json.loads(str(z["meta"]))
        arrays = {k: z[k] for k in _FIELDS}
    ex, ey, eh = meta["end"]
    return SubSegments(name=meta["name"], category=meta["category"], width=meta["width"],
                       segment_names=tuple(meta["segment_names"]), end_x=ex, end_y=ey,
                       end_heading=eh, **arrays)


def track_subsegments(name_or_path: str | Path) -> SubSegments:
    """Sub-segments of a shipped track name, an installed TORCS track name, or an XML path."""
    key = str(name_or_path)
    if key in SHIPPED:
        return load_subsegments(DATA_DIR / f"{key}.npz")
    path = Path(key)
    if path.suffix == ".xml":
        if not path.is_file():
            raise FileNotFoundError(f"track file {path} does not exist")
        return parse_track(path)
    found = sorted(TORCS_TRACKS.glob(f"*/{key}/{key}.xml"))
    if found:
        return parse_track(found[0])
    raise ValueError(f"unknown track {key!r}: use one of {SHIPPED}, the name of a track "
                     f"installed under {TORCS_TRACKS}, or a path to a TORCS track .xml")


def load_track(name_or_path: str | Path) -> Track:
    """The :class:`Track` for ``"aalborg"``, ``"alpine-1"``, an installed name or an XML path."""
    return track_from_subsegments(track_subsegments(name_or_path))


def _pad_rows(a: jax.Array, n: int) -> jax.Array:
    """Pad axis 0 to ``n`` by repeating the last row."""
    extra = n - a.shape[0]
    return a if extra == 0 else jnp.concatenate([a, jnp.repeat(a[-1:], extra, 0)], 0)


def pad_track(track: Track, n_seg: int, n_line: int, n_arc: int, w_line: int,
              w_arc: int, n_loc: int | None = None) -> Track:
    """Pad one track's arrays to the given sizes (padding is never indexed)."""
    def win(a: jax.Array, w: int) -> jax.Array:
        a = jnp.concatenate([a, jnp.repeat(a[:, -1:], w - a.shape[1], 1)], 1)
        return _pad_rows(a, n_seg)

    seg = {k: _pad_rows(getattr(track, k), n_seg) for k in
           ("x", "y", "heading", "curvature", "seg_len", "half_width_left",
            "half_width_right", "wall_left", "wall_right")}
    seg["s"] = jnp.concatenate([track.s, jnp.full((n_seg - track.s.shape[0],), jnp.inf,
                                                   track.s.dtype)])
    lines = {k: _pad_rows(getattr(track, k), n_line) for k in ("line_a", "line_e")}
    arcs = {k: _pad_rows(getattr(track, k), n_arc) for k in
            ("arc_c", "arc_r", "arc_a", "arc_b", "arc_o")}
    n_loc = track.loc_offsets.shape[0] if n_loc is None else n_loc
    loc = jnp.concatenate([track.loc_offsets, jnp.zeros((n_loc - track.loc_offsets.shape[0],),
                                                        jnp.int32)])
    return track.replace(**seg, **lines, **arcs, line_win=win(track.line_win, w_line),
                         arc_win=win(track.arc_win, w_arc), loc_offsets=loc)


def stack_tracks(tracks: list[Track]) -> Track:
    """Pad tracks to common shapes and stack them along a new leading axis (for vmap)."""
    if not tracks:
        raise ValueError("stack_tracks needs at least one track")
    sizes = dict(
        n_seg=max(t.x.shape[0] for t in tracks),
        n_line=max(t.line_a.shape[0] for t in tracks),
        n_arc=max(t.arc_c.shape[0] for t in tracks),
        w_line=max(t.line_win.shape[1] for t in tracks),
        w_arc=max(t.arc_win.shape[1] for t in tracks),
        n_loc=max(t.loc_offsets.shape[0] for t in tracks),
    )
    padded = [pad_track(t, **sizes) for t in tracks]
    return jax.tree.map(lambda *xs: jnp.stack(xs), *padded)


def pad_like(track: Track, other: Track) -> Track:
    """Pad ``track`` to the array shapes of ``other`` (both unstacked)."""
    return pad_track(track, other.x.shape[0], other.line_a.shape[0], other.arc_c.shape[0],
                     other.line_win.shape[1], other.arc_win.shape[1],
                     other.loc_offsets.shape[0])
