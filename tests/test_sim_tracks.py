"""Track geometry: TORCS's own figures, closure, heading, every installed track, stacking."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from sim_track.sensors import centreline_pose
from sim_track.trackfile import installed_tracks, parse_track
from sim_track.tracks import TORCS_TRACKS, load_subsegments, load_track, stack_tracks

DATA = Path(__file__).parents[1] / "sim_track" / "data"
HAVE_TORCS = (TORCS_TRACKS / "road" / "aalborg" / "aalborg.xml").is_file()
needs_torcs = pytest.mark.skipif(
    not HAVE_TORCS, reason=f"torcs-data not installed (no {TORCS_TRACKS}); "
    "apt-get install torcs-data to run the parser on the real XML")

# TORCS 1.3.7's own figures (track length in m, number of sub-segments).
TORCS_FIGURES = {"aalborg": (2587.54, 371), "alpine-1": (6355.65, 1179)}


@pytest.mark.parametrize("name", sorted(TORCS_FIGURES))
def test_shipped_track_matches_torcs(name):
    sub = load_subsegments(DATA / f"{name}.npz")
    length, n = TORCS_FIGURES[name]
    assert sub.n == n
    assert abs(sub.total_length - length) < 0.02
    assert sub.closure_m < 0.05
    assert np.degrees(sub.end_heading) == pytest.approx(-360.0, abs=1e-6)


@needs_torcs
@pytest.mark.parametrize("name", sorted(TORCS_FIGURES))
def test_parser_reproduces_shipped_data(name):
    sub = parse_track(TORCS_TRACKS / "road" / name / f"{name}.xml")
    shipped = load_subsegments(DATA / f"{name}.npz")
    length, n = TORCS_FIGURES[name]
    assert sub.n == n and abs(sub.total_length - length) < 0.02
    for field in ("x", "y", "heading", "curvature", "length", "s", "wall_left", "wall_right"):
        np.testing.assert_allclose(getattr(sub, field), getattr(shipped, field), atol=1e-9)


@needs_torcs
def test_every_installed_track_parses_and_closes():
    paths = installed_tracks()
    assert len(paths) >= 30, paths
    for p in paths:
        sub = parse_track(p)
        assert sub.n > 10 and sub.total_length > 500.0, p
        assert sub.closure_m < 0.3, (p, sub.closure_m)
        turn = abs(np.degrees(sub.end_heading))
        # loops turn once; figure-of-eight layouts (wheel-2) turn net zero
        assert min(abs(turn - 360.0), turn) < 0.1, (p, turn)
        assert np.all(sub.length > 0) and np.all(np.diff(sub.s) > 0), p


@needs_torcs
def test_every_installed_track_builds_a_jax_track():
    for p in installed_tracks():
        tr = load_track(p)
        assert int(tr.n_seg) == tr.x.shape[0]
        assert tr.line_win.shape[0] == tr.x.shape[0] and tr.arc_win.shape[1] >= 1


def _write_track(path: Path, segments: str, steplen: str = "10") -> Path:
    path.write_text(f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE params SYSTEM "params.dtd" [
<!ENTITY default-surfaces SYSTEM "surfaces.xml">
]>
<params name="t" type="param">
  <section name="Header"><attstr name="name" val="Test"/><attnum name="version" val="4"/>
  </section>
  &default-surfaces;
  <section name="Main Track">
    <attnum name="width" unit="ft" val="40"/>
    <attnum name="profil steps length" unit="m" val="{steplen}"/>
    <section name="Track Segments">{segments}</section>
  </section>
</params>""")
    return path


def _seg(name: str, kind: str, **att: tuple[str, float]) -> str:
    body = "".join(f'<attnum name="{k.replace("_", " ")}" unit="{u}" val="{v}"/>'
                   for k, (u, v) in att.items())
    return f'<section name="{name}"><attstr name="type" val="{kind}"/>{body}</section>'


def test_splitting_rules_and_units(tmp_path):
    # a rounded square: four 100 m straights and four 90 deg left turns of radius 50 m
    segs = "".join(_seg(f"s{i}", "str", lg=("m", 100)) + _seg(
        f"c{i}", "lft", radius=("m", 50), arc=("deg", 90)) for i in range(4))
    sub = parse_track(_write_track(tmp_path / "sq.xml", segs))
    assert sub.width == pytest.approx(40 * 0.3048)
    # int(100 / 10) + 1 = 11 pieces per straight, int(78.54 / 10) + 1 = 8 per turn
    assert sub.n == 4 * (11 + 8)
    assert sub.total_length == pytest.approx(400 + 2 * np.pi * 50, rel=1e-12)
    assert sub.closure_m < 1e-9
    assert np.degrees(sub.end_heading) == pytest.approx(360.0)


def test_spiral_arcs_sum_to_the_segment_arc(tmp_path):
    segs = (_seg("a", "rgt", radius=("m", 30), end_radius=("m", 90), arc=("deg", 180))
            + _seg("b", "rgt", radius=("m", 60), arc=("rad", np.pi)))
    sub = parse_track(_write_track(tmp_path / "sp.xml", segs, steplen="7"))
    first = sub.segment_id == 0
    turned = np.sum(np.abs(sub.curvature[first]) * sub.length[first])
    assert turned == pytest.approx(np.pi, rel=1e-12)
    radii = 1.0 / np.abs(sub.curvature[first])
    assert radii[0] == pytest.approx(30) and radii[-1] == pytest.approx(90)
    assert np.all(np.diff(radii) > 0)
    # TORCS rescales the common sub-length so the arcs sum exactly, not the length
    assert np.ptp(sub.length[first]) < 1e-9
    assert sub.length[first].sum() != pytest.approx(60 * np.pi, rel=1e-6)


def test_bad_input_errors(tmp_path):
    with pytest.raises(ValueError, match="aalborg"):
        load_track("no-such-track")
    with pytest.raises(ValueError, match="'str', 'lft', 'rgt'"):
        parse_track(_write_track(tmp_path / "bad.xml", _seg("x", "zigzag", lg=("m", 5))))
    with pytest.raises(ValueError, match="unknown unit"):
        parse_track(_write_track(tmp_path / "u.xml", _seg("x", "str", lg=("parsec", 5))))


@pytest.mark.parametrize("name", sorted(TORCS_FIGURES))
def test_centreline_is_continuous(name):
    tr = load_track(name)
    n = int(tr.n_seg)
    i = jnp.arange(n)
    x, y, h = centreline_pose(tr, i, tr.seg_len[i])
    j = (i + 1) % n
    gap = np.hypot(np.asarray(x - tr.x[j]), np.asarray(y - tr.y[j]))
    assert gap.max() < 0.05  # the last gap is the loop closure
    assert np.median(gap) < 1e-3
    dh = np.asarray((h - tr.heading[j] + np.pi) % (2 * np.pi) - np.pi)
    assert np.abs(dh).max() < 1e-4


def test_stack_tracks_pads_and_keeps_values():
    a, b = load_track("aalborg"), load_track("alpine-1")
    st = stack_tracks([a, b])
    assert st.x.shape == (2, b.x.shape[0])
    assert st.arc_win.shape[-1] == max(a.arc_win.shape[1], b.arc_win.shape[1])
    assert int(st.n_seg[0]) == 371 and int(st.n_seg[1]) == 1179
    np.testing.assert_array_equal(np.asarray(st.x[0, :371]), np.asarray(a.x))
    np.testing.assert_array_equal(np.asarray(st.arc_win[0, :371, : a.arc_win.shape[1]]),
                                  np.asarray(a.arc_win))
    assert float(st.length[1]) == pytest.approx(6355.64, abs=0.02)
