"""The automatic gearbox of both backends: the gear for a speed, one rule for floats, NumPy, JAX.

Both backends shift by speed, as the common gym_torcs client does: gear 1, and one gear more
above each of ``GEAR_UP_KMH`` (speedX, km/h). The TORCS backend sends this gear with every
action (``torcs_bridge.pool``, ``torcs_bridge.native``: the thresholds are passed to the C++
step from here); the JAX car (``sim_track.car``) picks its gear with the same function.

The rule has no hysteresis. Under full throttle TORCS's car1-trb1 needs about 0.15 s per
shift (its ``shift time``) without drive, loses about 0.7 km/h meanwhile and, near 140 km/h,
falls back below the 4-5 threshold before it can accelerate through it: the gearbox hunts
between 4th and 5th and the car stays at about 140 km/h (measured, see
``benchmarks/sim_vs_torcs.py``). TORCS takes no new gear request until the clutch of the last
shift is released (simuv2 ``SimGearboxUpdate``); the JAX car models both the shift time and
that wait (``sim_track.car._shift``). Without the wait, a car at part throttle that crosses a
threshold shifts back at once and can stay there for tens of seconds.
"""

from __future__ import annotations

from typing import Any

import numpy as np

GEAR_UP_KMH = (50.0, 80.0, 110.0, 140.0, 170.0)  # gym_torcs' automatic gearbox
N_GEARS = len(GEAR_UP_KMH) + 1


def gear_for_float(speed_x_kmh: float) -> int:
    """The gear for one speed (plain floats, no NumPy overhead)."""
    g = 1
    for up in GEAR_UP_KMH:
        if speed_x_kmh > up:
            g += 1
    return g


def gear_for(speed_x_kmh: Any, xp: Any = np) -> Any:
    """The gear (int32) for speeds in km/h: 1 + the number of thresholds strictly below."""
    v = xp.asarray(speed_x_kmh)
    ups = xp.asarray(GEAR_UP_KMH, dtype=v.dtype if xp.issubdtype(v.dtype, xp.floating)
                     else xp.float32)
    return 1 + xp.sum(v[..., None] > ups, axis=-1).astype(xp.int32)


__all__ = ["GEAR_UP_KMH", "N_GEARS", "gear_for", "gear_for_float"]
