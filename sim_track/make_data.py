"""Generate the shipped track files: ``python -m sim_track.make_data [--torcs-tracks DIR]``.

Parses Aalborg and Alpine-1 from Debian's ``torcs-data`` XML and writes
``sim_track/data/{aalborg,alpine-1}.npz`` (centreline sub-segments, float64, a few tens of
KB) with their provenance (source path, SHA-256 of the XML, package version).
"""

from __future__ import annotations

import argparse
import hashlib
import subprocess
from pathlib import Path

from sim_track.trackfile import parse_track
from sim_track.tracks import DATA_DIR, SHIPPED, TORCS_TRACKS, save_subsegments


def _package_version() -> str:
    try:
        out = subprocess.run(["dpkg-query", "-W", "-f=${Version}", "torcs-data"],
                             capture_output=True, text=True, check=True, timeout=10)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def main(argv: list[str] | None = None) -> None:
    """Write the shipped track data files."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--torcs-tracks", type=Path, default=TORCS_TRACKS)
    ap.add_argument("--out", type=Path, default=DATA_DIR)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for name in SHIPPED:
        xml = args.torcs_tracks / "road" / name / f"{name}.xml"
        if not xml.is_file():
            raise SystemExit(f"{xml} not found: install Debian's torcs-data or pass "
                             "--torcs-tracks")
        sub = parse_track(xml)
        prov = {"source": str(xml), "sha256": hashlib.sha256(xml.read_bytes()).hexdigest(),
                "torcs_data_version": _package_version(),
                "generator": "python -m sim_track.make_data"}
        path = args.out / f"{name}.npz"
        save_subsegments(sub, path, prov)
        print(f"{path}: {sub.n} sub-segments, {sub.total_length:.2f} m, "
              f"closure {sub.closure_m * 1000:.1f} mm")


if __name__ == "__main__":
    main()
