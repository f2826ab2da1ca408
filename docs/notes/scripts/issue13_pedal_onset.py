"""Issue 13's pedal onsets in real TORCS: the acceleration per 0.02 s step around a pedal change.

    python docs/notes/scripts/issue13_pedal_onset.py   (needs python -m torcs_bridge.install)

Full throttle to 95-100 km/h, then 1 s of coasting and the pedal (brake 1, throttle 1,
brake 0.5); and full throttle straight into full brake at 100 and 200 km/h. Prints the
m/s^2 of each step: the first after the change over the settled ones is the onset share.
"""

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
from benchmarks import sim_vs_torcs as B  # noqa: E402
from sim_track import gearbox  # noqa: E402


def accel_per_step(v0: float, cmd: tuple[float, float], coast_steps: int) -> np.ndarray:
    """(accel, brake) = cmd after coast_steps of coasting once speedX reaches v0."""
    st: dict[str, int] = {}

    def pol(s, k):
        if "k" not in st and s["speedX"][0] >= v0:
            st["k"] = k
        if "k" not in st:
            return B._axis(s), 1.0, 0.0, B._rpm_gear(s)
        g = gearbox.gear_for_float(s["speedX"][0])
        if k < st["k"] + coast_steps:
            return B._axis(s), 0.0, 0.0, g
        st.setdefault("k1", k)
        return (B._axis(s), *cmd, g)

    rec = B.torcs_run(B.STRAIGHT, pol, 900)
    k1 = st["k1"]
    t = np.array([r["t"] for r in rec[k1 - 4:k1 + 12]])
    v = np.array([r["v"] for r in rec[k1 - 4:k1 + 12]])
    return np.diff(v) / np.diff(t) / 3.6


for label, v0, cmd, coast in (("full brake after coasting", 100.0, (0.0, 1.0), 50),
                              ("full throttle after coasting", 100.0, (1.0, 0.0), 50),
                              ("half brake after coasting", 100.0, (0.0, 0.5), 50),
                              ("full throttle to full brake", 100.0, (0.0, 1.0), 0),
                              ("full throttle to full brake", 200.0, (0.0, 1.0), 0)):
    a = accel_per_step(v0, cmd, coast)
    before, settled = a[2], a[6]
    print(f"{label} ({v0:.0f} km/h): m/s^2 per step {np.round(a, 2).tolist()}; first step "
          f"after the change {(a[3] - before) / (settled - before):.0%} of the change")
