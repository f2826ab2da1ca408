"""A scripted driver for tests, the install check and benchmarks: follow the track axis."""

from __future__ import annotations

import math

from sim_track.gearbox import gear_for_float


def follow_axis(
    angle: float, track_pos: float, speed_x: float, target_kmh: float = 50.0
) -> tuple[float, float, float]:
    """(steer, accel, brake) that keep the car near the axis at about target_kmh.

    The classic snakeoil rule: steer = angle * 10 / pi - trackPos * 0.1 (SCR signs).
    """
    steer = max(-1.0, min(1.0, angle * 10.0 / math.pi - track_pos * 0.10))
    accel = 0.4 if speed_x < target_kmh else 0.0
    brake = 0.2 if speed_x > target_kmh + 15.0 else 0.0
    return steer, accel, brake


def gear_for(speed_x: float, current: int = 1, down_margin_kmh: float = 0.0) -> int:
    """The shared gearbox rule for one speed (``sim_track.gearbox.gear_for_float``)."""
    return gear_for_float(speed_x, current, down_margin_kmh)
