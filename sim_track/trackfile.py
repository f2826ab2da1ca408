"""TORCS track-file parser (format versions 3 and 4): XML -> centreline sub-segments (NumPy).

The centreline is integrated with TORCS's own segment-splitting rules (``CreateSegRing`` in
TORCS 1.3.7's ``src/modules/track/track4.cpp``; version 3 uses the same rules):

- a straight has length ``lg``; a curve (``lft``/``rgt``) has ``radius``, optional
  ``end radius`` and ``arc``, and length ``(radius + end radius) / 2 * arc``;
- with a spline profile (the default) a segment is split into ``int(length / steplen) + 1``
  sub-segments, where ``steplen`` is the segment's ``profil steps length`` or the main
  track's; an explicit ``profil steps`` count wins; a ``linear`` profile gives one;
- a curve whose radius changes steps its radius linearly from ``radius`` to ``end radius``
  over the sub-segments and rescales their common length so the sub-arcs sum to ``arc``;
- the start pose is the origin, heading +x; left turns increase the heading;
- the walls (``AddSides`` there): each side's barrier stands at the outer edge of its border
  and side, ``width / 2 + border width + side width`` from the centreline. A segment's side
  runs from ``start width`` (default: the previous segment's end width; the first segment's
  is the main track's side ``width``) to ``end width`` (default: the segment's ``width``,
  itself defaulting to the start width), linearly over its sub-segments; a border keeps
  its ``width`` until a segment gives another (main track's, default 0).

Units are converted to SI as TORCS's ``GfParmGetNum`` does (m, ft, cm, mm, km; deg, rad).
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_UNITS = {
    None: 1.0, "": 1.0, "m": 1.0, "M": 1.0, "meter": 1.0, "meters": 1.0,
    "km": 1000.0, "cm": 0.01, "mm": 0.001, "ft": 0.3048, "feet": 0.3048,
    "in": 0.0254, "inch": 0.0254, "inches": 0.0254,
    "rad": 1.0, "deg": np.pi / 180.0, "%": 0.01,
}
_KEEP_ENTITIES = {"amp", "lt", "gt", "quot", "apos"}
_SEGMENT_LISTS = ("Track Segments", "segments")


@dataclass(frozen=True)
class SubSegments:
    """TORCS sub-segments of a track, in driving order from the start line (float64).

    Per sub-segment: start point (x, y) of the centreline, start heading (rad), signed
    curvature (1/m, positive for left turns), length (m), arc length from the start line
    at its start (m), the index of the XML segment it came from, and the distance (m) from
    the centreline to the left and right walls at its start and end (``[n, 2]`` each).
    """

    name: str
    category: str
    width: float
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    curvature: np.ndarray
    length: np.ndarray
    s: np.ndarray
    segment_id: np.ndarray
    wall_left: np.ndarray
    wall_right: np.ndarray
    segment_names: tuple[str, ...]
    end_x: float
    end_y: float
    end_heading: float

    @property
    def n(self) -> int:
        """Number of sub-segments."""
        return int(self.length.shape[0])

    @property
    def total_length(self) -> float:
        """Track length (m): the sum of the sub-segment lengths, as TORCS reports it."""
        return float(self.length.sum())

    @property
    def closure_m(self) -> float:
        """Distance (m) between the centreline's end point and its start point."""
        return float(np.hypot(self.end_x - self.x[0], self.end_y - self.y[0]))


def _parse_xml(path: Path) -> ET.Element:
    """Parse a TORCS params XML, dropping the DOCTYPE and its external entities."""
    raw = path.read_bytes()
    raw = re.sub(rb"<!DOCTYPE[^\[>]*\[.*?\]\s*>", b"", raw, flags=re.S)
    raw = re.sub(rb"<!DOCTYPE[^>]*>", b"", raw)

    def entity(m: re.Match[bytes]) -> bytes:
        return m.group(0) if m.group(1).decode() in _KEEP_ENTITIES else b""

    raw = re.sub(rb"&([A-Za-z_][\w.-]*);", entity, raw)
    try:
        return ET.fromstring(raw)
    except ET.ParseError as err:
        raise ValueError(f"{path}: not a readable TORCS track XML ({err})") from err


def _child(sec: ET.Element, name: str) -> ET.Element | None:
    for c in sec.findall("section"):
        if c.get("name") == name:
            return c
    return None


def _num(sec: ET.Element | None, name: str, default: float | None = None) -> float | None:
    """An ``attnum`` of ``sec`` converted to SI units, or ``default`` when absent."""
    if sec is None:
        return default
    for a in sec.findall("attnum"):
        if a.get("name") == name:
            unit = a.get("unit")
            if unit not in _UNITS:
                raise ValueError(f"attribute {name!r}: unknown unit {unit!r}; known: "
                                 f"{sorted(k for k in _UNITS if k)}")
            return float(a.get("val")) * _UNITS[unit]
    return default


def _str(sec: ET.Element | None, name: str, default: str | None = None) -> str | None:
    if sec is None:
        return default
    for a in sec.findall("attstr"):
        if a.get("name") == name:
            return a.get("val")
    return default


def _steps(seg: ET.Element, length: float, global_steplen: float) -> int:
    """Number of sub-segments TORCS splits a segment into."""
    if _str(seg, "profil", "spline") != "spline":
        return 1
    steps = int(_num(seg, "profil steps", 1.0))
    if steps == 1:
        steplen = _num(seg, "profil steps length", global_steplen)
        steps = int(length / steplen) + 1 if steplen else 1
    return steps


_SIDES = ("Left", "Right")


def _main_sides(main: ET.Element) -> dict[str, list[float]]:
    """Per side: [side end width, border width] before the first segment (``InitSides``)."""
    return {side: [_num(_child(main, f"{side} Side"), "width", 0.0),
                   _num(_child(main, f"{side} Border"), "width", 0.0)] for side in _SIDES}


def _segment_sides(seg: ET.Element, state: dict[str, list[float]]
                   ) -> dict[str, tuple[float, float, float]]:
    """Per side: (side start width, side end width, border width) of a segment; updates
    ``state`` (the running end width and border width) as ``AddSides`` does."""
    out = {}
    for side in _SIDES:
        sec = _child(seg, f"{side} Side")
        sw = _num(sec, "start width", state[side][0])
        ew = _num(sec, "end width", _num(sec, "width", sw))
        bw = _num(_child(seg, f"{side} Border"), "width", state[side][1])
        state[side] = [ew, bw]
        out[side] = (sw, ew, bw)
    return out


def parse_track(path: str | Path) -> SubSegments:
    """Integrate a TORCS track XML (format 3 or 4) into its sub-segments.

    Args:
      path: a TORCS track file, e.g. ``.../tracks/road/aalborg/aalborg.xml``.
    Returns:
      The sub-segments, in float64.
    """
    path = Path(path)
    root = _parse_xml(path)
    header = _child(root, "Header")
    main = _child(root, "Main Track")
    if main is None:
        raise ValueError(f"{path}: no 'Main Track' section; is it a TORCS track file?")
    segs = next((s for n in _SEGMENT_LISTS if (s := _child(main, n)) is not None), None)
    if segs is None:
        raise ValueError(f"{path}: 'Main Track' has none of the segment lists {_SEGMENT_LISTS}")
    width = _num(main, "width", 15.0)
    global_steplen = _num(main, "profil steps length", 0.0)

    x = y = alf = 0.0
    out: dict[str, list] = {k: [] for k in ("x", "y", "h", "k", "len", "s", "id", "wl", "wr")}
    sides = _main_sides(main)
    names: list[str] = []
    tot = 0.0
    for seg in segs.findall("section"):
        kind = _str(seg, "type")
        if kind is None:
            continue
        if kind == "str":
            length, radius, radius_end, arc = _num(seg, "lg", 0.0), 0.0, 0.0, 0.0
        elif kind in ("lft", "rgt"):
            radius = _num(seg, "radius", 0.0)
            radius_end = _num(seg, "end radius", radius)
            arc = _num(seg, "arc", 0.0)
            length = (radius + radius_end) / 2.0 * arc
        else:
            raise ValueError(f"{path}: segment {seg.get('name')!r} has type {kind!r}; "
                             "allowed: 'str', 'lft', 'rgt'")
        steps = _steps(seg, length, global_steplen)
        cur_len = length / steps
        cur_arc = arc / steps
        dradius = (radius_end - radius) / steps
        if radius_end != radius and steps != 1:
            dradius = (radius_end - radius) / (steps - 1)
            tmp_angle, tmp_radius = 0.0, radius
            for _ in range(steps):
                tmp_angle += cur_len / tmp_radius
                tmp_radius += dradius
            cur_len *= arc / tmp_angle
        seg_id = len(names)
        names.append(str(seg.get("name")))
        walls = {side: (width / 2.0 + bw, sw, (ew - sw) / steps)
                 for side, (sw, ew, bw) in _segment_sides(seg, sides).items()}
        r = radius
        for step in range(steps):
            for side, key in zip(_SIDES, ("wl", "wr"), strict=True):
                base, sw, kew = walls[side]
                out[key].append((base + sw + step * kew, base + sw + (step + 1) * kew))
            if kind != "str" and dradius != 0:
                cur_arc = cur_len / r
            turn = 0.0 if kind == "str" else (cur_arc if kind == "lft" else -cur_arc)
            k = 0.0 if kind == "str" else (1.0 / r if kind == "lft" else -1.0 / r)
            out["x"].append(x)
            out["y"].append(y)
            out["h"].append(alf)
            out["k"].append(k)
            out["len"].append(cur_len)
            out["s"].append(tot)
            out["id"].append(seg_id)
            if kind == "str":
                x += cur_len * np.cos(alf)
                y += cur_len * np.sin(alf)
            else:
                # chord of a circular arc of radius r turning by `turn`
                chord = 2.0 * r * np.sin(abs(turn) / 2.0)
                mid = alf + turn / 2.0
                x += chord * np.cos(mid)
                y += chord * np.sin(mid)
            alf += turn
            tot += cur_len
            if kind != "str":
                r += dradius
    if not names:
        raise ValueError(f"{path}: the track has no segments")
    arr = {k: np.asarray(v, dtype=np.float64) for k, v in out.items()}
    return SubSegments(
        name=_str(header, "name", path.stem) or path.stem,
        category=_str(header, "category", "") or "",
        width=float(width),
        x=arr["x"], y=arr["y"], heading=arr["h"], curvature=arr["k"],
        length=arr["len"], s=arr["s"], segment_id=arr["id"].astype(np.int32),
        wall_left=arr["wl"], wall_right=arr["wr"],
        segment_names=tuple(names), end_x=float(x), end_y=float(y), end_heading=float(alf),
    )


def installed_tracks(root: str | Path = "/usr/share/games/torcs/tracks") -> list[Path]:
    """Every track XML under a TORCS data ``tracks`` folder (``CATEGORY/NAME/NAME.xml``)."""
    root = Path(root)
    return sorted(p for p in root.glob("*/*/*.xml") if p.stem == p.parent.name)
