"""The automatic gearbox of both backends: the gear for a speed, one rule for floats, NumPy, JAX.

Both backends shift by speed, as the common gym_torcs client does: gear 1, and one gear more
above each of ``GEAR_UP_KMH`` (speedX, km/h). The TORCS backend sends this gear with every
action (``torcs_bridge.pool``, ``torcs_bridge.native``: the thresholds are passed to the C++
step from here); the JAX car (``sim_track.car``) picks its gear with the same function.

By default the rule has no hysteresis (``down_margin_kmh`` adds some). Under full throttle
TORCS's car1-trb1 needs about 0.15 s per shift (its ``shift time``) without drive, loses
about 0.7 km/h meanwhile and, near 140 km/h, falls back below the 4-5 threshold before it
can accelerate through it: the gearbox hunts between 4th and 5th and the car stays at about
140 km/h (measured, see ``benchmarks/sim_vs_torcs.py``). TORCS takes no new gear request
until the clutch of the last shift is released (simuv2 ``SimGearboxUpdate``); the JAX car
models both the shift time and that wait (``sim_track.car._shift``). Without the wait, a car
at part throttle that crosses a threshold shifts back at once and can stay there for tens of
seconds. With a small brake held (trained actors hold about 2 %) the car hunts at 50 or
80 km/h as well, in both backends, for as long as the pedals stay; 3 km/h of hysteresis
removes these knife edges (``benchmarks.sim_vs_torcs``: the launch trace within 3 % of
TORCS's with it in both backends, 14 % without).
"""

from __future__ import annotations

from typing import Any

import numpy as np

GEAR_UP_KMH = (50.0, 80.0, 110.0, 140.0, 170.0)  # gym_torcs' automatic gearbox
N_GEARS = len(GEAR_UP_KMH) + 1
GEAR_DOWN_MARGIN_KMH = 0.0  # the default: no hysteresis, gym_torcs' rule exactly


def gear_for_float(speed_x_kmh: float, current: int = 1, down_margin_kmh: float = 0.0) -> int:
    """The gear for one speed (plain floats, no NumPy overhead); see :func:`gear_for`."""
    up = down = 1
    for t in GEAR_UP_KMH:
        up += speed_x_kmh > t
        down += speed_x_kmh > t - down_margin_kmh
    return min(max(current, up), down)


def gear_for(speed_x_kmh: Any, xp: Any = np, current: Any = None,
             down_margin_kmh: Any = 0.0) -> Any:
    """The gear (int32) for speeds in km/h: 1 + the number of thresholds strictly below.

    With ``down_margin_kmh`` m > 0 and the ``current`` gear, the rule has hysteresis: it
    shifts up above a threshold as before but down only below the threshold minus m, so a
    car that loses a few tenths of a km/h during the shift's 0.15 s without drive does not
    fall straight back (with a small brake held it otherwise hunts between two gears, held
    at the threshold: the trap issue 13's notes describe). m = 0 is gym_torcs' rule exactly,
    whatever ``current``.
    """
    v = xp.asarray(speed_x_kmh)
    dt = v.dtype if xp.issubdtype(v.dtype, xp.floating) else xp.float32
    ups = xp.asarray(GEAR_UP_KMH, dtype=dt)
    up = 1 + xp.sum(v[..., None] > ups, axis=-1).astype(xp.int32)
    if current is None:
        return up
    down = 1 + xp.sum(v[..., None] > ups - xp.asarray(down_margin_kmh, dt)[..., None],
                      axis=-1).astype(xp.int32)
    return xp.minimum(xp.maximum(xp.asarray(current, xp.int32), up), down)


__all__ = ["GEAR_DOWN_MARGIN_KMH", "GEAR_UP_KMH", "N_GEARS", "gear_for", "gear_for_float"]
