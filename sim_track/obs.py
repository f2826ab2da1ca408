"""The one observation and reward shared by both backends (paper Table 4 and Eq. 15).

Observation: 29 values in the order and scaling of the common DDPG-on-TORCS client
(the paper's reference [45]), computed from SCR-unit sensor readings:

    index  value                     SCR unit        scale
    0      angle                     rad             / pi
    1-19   track (19 rangefinders)   m (cap 200)     / 200
    20     trackPos                  1 = left edge   1
    21     speedX                    km/h            / 300
    22     speedY                    km/h            / 300
    23     speedZ                    km/h            / 300
    24-27  wheelSpinVel (4)          rad/s           / 100
    28     rpm                       rpm             / 10000

Both functions work on NumPy or JAX arrays (pass ``xp=numpy`` or ``xp=jax.numpy``), so the
TORCS bridge (host side, NumPy) and the JAX car compute them with the same code.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

OBS_DIM = 29
ACTION_DIM = 3  # steer [-1, 1], accel [0, 1], brake [0, 1]
N_RANGEFINDERS = 19
RANGEFINDER_RANGE_M = 200.0

# The rangefinder angles that the common gym_torcs client (snakeoil3_gym.py) sends in its
# SCR(init ...) message: dense around the heading, +/-45 deg at the sides. Degrees relative
# to the car axis, positive to the LEFT in this project; SCR counts them positive to the
# right, so torcs_bridge negates them on the wire.
DEFAULT_RANGEFINDER_ANGLES_DEG = (
    -45.0, -19.0, -12.0, -7.0, -4.0, -2.5, -1.7, -1.0, -0.5, 0.0,
    0.5, 1.0, 1.7, 2.5, 4.0, 7.0, 12.0, 19.0, 45.0,
)

# Slices of the observation vector, for readers of it.
ANGLE = slice(0, 1)
TRACK = slice(1, 20)
TRACK_POS = slice(20, 21)
SPEED = slice(21, 24)
WHEEL_SPIN = slice(24, 28)
RPM = slice(28, 29)

OBS_NAMES = (
    ("angle",)
    + tuple(f"track_{i}" for i in range(N_RANGEFINDERS))
    + ("trackPos", "speedX", "speedY", "speedZ")
    + tuple(f"wheelSpinVel_{i}" for i in range(4))
    + ("rpm",)
)

ACTION_LOW = np.array([-1.0, 0.0, 0.0], dtype=np.float32)
ACTION_HIGH = np.array([1.0, 1.0, 1.0], dtype=np.float32)


def build_obs(
    angle: Any,
    track: Any,
    track_pos: Any,
    speed_x: Any,
    speed_y: Any,
    speed_z: Any,
    wheel_spin_vel: Any,
    rpm: Any,
    xp: Any = np,
) -> Any:
    """Scaled 29-value observation from SCR-unit sensors (rad, m, km/h, rad/s, rpm).

    Scalars may carry leading batch dimensions; ``track`` ends in 19 and
    ``wheel_spin_vel`` in 4.
    """
    scalars = lambda v: xp.asarray(v, dtype=xp.float32)[..., None]  # noqa: E731
    return xp.concatenate(
        [
            scalars(angle) / math.pi,
            xp.asarray(track, dtype=xp.float32) / RANGEFINDER_RANGE_M,
            scalars(track_pos),
            scalars(speed_x) / 300.0,
            scalars(speed_y) / 300.0,
            scalars(speed_z) / 300.0,
            xp.asarray(wheel_spin_vel, dtype=xp.float32) / 100.0,
            scalars(rpm) / 10000.0,
        ],
        axis=-1,
    )


def reward(speed_x: Any, angle: Any, track_pos: Any, xp: Any = np) -> Any:
    """Eq. 15 with |.| on the transverse term: Vx cos(angle) - |Vx sin(angle)| - Vx |trackPos|.

    ``speed_x`` in km/h (SCR units), ``angle`` in rad, ``track_pos`` in road half-widths.
    """
    return (
        speed_x * xp.cos(angle)
        - xp.abs(speed_x * xp.sin(angle))
        - speed_x * xp.abs(track_pos)
    )


def clip_action(action: Any, xp: Any = np) -> Any:
    """Clip (steer, accel, brake) to [-1, 1] x [0, 1] x [0, 1]."""
    return xp.clip(action, xp.asarray(ACTION_LOW), xp.asarray(ACTION_HIGH))
