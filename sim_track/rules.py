"""The episode rules shared by both backends, defined once (NumPy, JAX or plain floats).

A step's readings decide whether the episode ends:

- off the road: |trackPos| > 1; it ends the episode only when ``offroad_ends``;
- backwards: cos(angle) < 0 (always ends it);
- no progress: speedX * cos(angle) < ``min_progress_kmh`` (km/h) for ``no_progress_steps``
  consecutive steps (0 disables the rule);
- truncated (not terminated) after ``max_steps`` steps; the backends apply that one, with
  their own extra reasons (TORCS ending the race, faults).

Named sets (``RULE_SETS``, built by :func:`rules`):

- ``"paper"``: the project's rules so far: off the road ends the episode, backwards ends
  it, no progress for 100 steps below 5 km/h ends it.
- ``"reference"``: the DDPG-on-TORCS reference code (yanpanlau/DDPG-Keras-Torcs,
  ``gym_torcs.py``): off the road does not end the episode (that check is commented out
  there), running backwards does; its no-progress check (5 km/h,
  ``termination_limit_progress``) is commented out too, so ``no_progress_steps`` is 0 and
  may be set.

``barrier_track_pos`` is for the JAX car only, which has no barriers: under rules that let
a car leave the road, its episode ends (terminated, ``past_barrier``) once |trackPos|
exceeds it, standing in for the walls that hold a car in TORCS. TORCS ignores it.

:func:`check` applies the rules to one step's readings with an array namespace ``xp``:
``jax.numpy`` (the JAX env, rules fields as arrays in EnvParams), ``numpy``, or
:data:`PY` for plain Python floats. :func:`check_float` is the same function spelled for
one car's floats without that indirection, for the TORCS pool's per-car step (tested equal
to ``check``); it must match the C++ step in ``torcs_bridge/native/woa_step.cc`` bit for
bit and uses ``math.cos``, libm's cos, as the C++ does.
"""

from __future__ import annotations

import dataclasses
import math
from types import SimpleNamespace
from typing import Any

# Aalborg's main track: 5 m half-width plus the 3 m "Left Side"/"Right Side" that end at its
# barriers (/usr/share/games/torcs/tracks/road/aalborg/aalborg.xml, "Main Track": width 10,
# sides 3 m). Sides vary per segment (0-15 m on Aalborg; Alpine-1 has a 1 m border and
# barriers at about 7 m of its 6 m half-width, 1.17), so this is one documented constant.
BARRIER_TRACK_POS = 1.6


@dataclasses.dataclass(frozen=True)
class EpisodeRules:
    """When an episode ends (see the module docstring); defaults are the "paper" set.

    Fields:
        max_steps: truncation step count (>= 1).
        min_progress_kmh: progress (speedX * cos(angle), km/h) below which a step counts
            as "no progress".
        no_progress_steps: consecutive no-progress steps that end the episode (0: never).
        offroad_ends: |trackPos| > 1 ends the episode.
        barrier_track_pos: JAX car only: |trackPos| past which the episode ends (its
            stand-in for TORCS's barriers; > 1). TORCS ignores it.
    """

    max_steps: int = 10_000
    min_progress_kmh: float = 5.0
    no_progress_steps: int = 100
    offroad_ends: bool = True
    barrier_track_pos: float = BARRIER_TRACK_POS

    def __post_init__(self) -> None:
        if isinstance(self.max_steps, bool) or int(self.max_steps) != self.max_steps \
                or self.max_steps < 1:
            raise ValueError(f"max_steps: must be an integer >= 1, got {self.max_steps!r}")
        if isinstance(self.no_progress_steps, bool) \
                or int(self.no_progress_steps) != self.no_progress_steps \
                or self.no_progress_steps < 0:
            raise ValueError("no_progress_steps: must be an integer >= 0 (0 disables the "
                             f"rule), got {self.no_progress_steps!r}")
        if not math.isfinite(float(self.min_progress_kmh)):
            raise ValueError(f"min_progress_kmh: must be finite, got {self.min_progress_kmh!r}")
        if not isinstance(self.offroad_ends, bool):
            raise ValueError(f"offroad_ends: must be True or False, got {self.offroad_ends!r}")
        if not float(self.barrier_track_pos) > 1.0:
            raise ValueError("barrier_track_pos: must be > 1 (road half-widths), got "
                             f"{self.barrier_track_pos!r}")
        # one canonical type per field, so equal rules have equal reprs (native.config_id)
        object.__setattr__(self, "max_steps", int(self.max_steps))
        object.__setattr__(self, "no_progress_steps", int(self.no_progress_steps))
        object.__setattr__(self, "min_progress_kmh", float(self.min_progress_kmh))
        object.__setattr__(self, "barrier_track_pos", float(self.barrier_track_pos))


FIELDS = tuple(f.name for f in dataclasses.fields(EpisodeRules))

RULE_SETS: dict[str, EpisodeRules] = {
    "paper": EpisodeRules(),
    "reference": EpisodeRules(min_progress_kmh=5.0, no_progress_steps=0, offroad_ends=False),
}


def rules(name: str | EpisodeRules = "paper", **overrides: Any) -> EpisodeRules:
    """The named rule set (or a given EpisodeRules) with fields replaced by ``overrides``.

    Overrides that are None are ignored (so callers can forward optional arguments).
    Raises ValueError naming the set or field and the allowed values.
    """
    if isinstance(name, EpisodeRules):
        base = name
    elif isinstance(name, str) and name in RULE_SETS:
        base = RULE_SETS[name]
    else:
        raise ValueError(f"rules: unknown rule set {name!r}; allowed: {sorted(RULE_SETS)} "
                         "or an EpisodeRules")
    unknown = sorted(set(overrides) - set(FIELDS))
    if unknown:
        raise ValueError(f"rules: unknown field(s) {unknown}; allowed: {list(FIELDS)}")
    given = {k: v for k, v in overrides.items() if v is not None}
    return dataclasses.replace(base, **given) if given else base


# An ``xp`` for plain Python floats (one car at a time, as the TORCS pool steps).
PY = SimpleNamespace(cos=math.cos, abs=abs, where=lambda c, a, b: a if c else b)


def check(track_pos: Any, angle: Any, speed_x: Any, no_progress: Any, r: Any,
          xp: Any = PY) -> tuple[Any, Any, Any, Any, Any]:
    """Apply the episode rules to one step's readings.

    Args:
        track_pos: trackPos (road half-widths; |x| > 1 off the road).
        angle: car heading minus track tangent (rad).
        speed_x: speedX (km/h).
        no_progress: the previous step's count of consecutive no-progress steps.
        r: the rules: an EpisodeRules, or anything with its fields (``offroad_ends``,
            ``min_progress_kmh``, ``no_progress_steps``), e.g. the JAX env's EnvParams,
            whose fields are arrays.
        xp: ``numpy``, ``jax.numpy`` or :data:`PY` (plain floats).

    Returns:
        (terminated, off_track, backwards, stuck, new no-progress count). ``off_track`` is
        the reading |trackPos| > 1 whether or not it ends the episode; truncation and the
        JAX car's barrier (:func:`past_barrier`) are the caller's.
    """
    cos_a = xp.cos(angle)
    count = xp.where(speed_x * cos_a < r.min_progress_kmh, no_progress + 1, 0)
    off = xp.abs(track_pos) > 1.0
    backwards = cos_a < 0.0
    stuck = (r.no_progress_steps > 0) & (count >= r.no_progress_steps)
    terminated = (off & r.offroad_ends) | backwards | stuck
    return terminated, off, backwards, stuck, count


def check_float(track_pos: float, angle: float, speed_x: float, no_progress: int,
                r: EpisodeRules) -> tuple[bool, bool, bool, bool, int]:
    """:func:`check` for one car's plain floats, without the ``xp`` indirection (the TORCS
    pool's per-car step; tested equal to ``check(..., xp=PY)`` and to NumPy's)."""
    cos_a = math.cos(angle)
    count = no_progress + 1 if speed_x * cos_a < r.min_progress_kmh else 0
    off = abs(track_pos) > 1.0
    backwards = cos_a < 0.0
    stuck = r.no_progress_steps > 0 and count >= r.no_progress_steps
    return (off and r.offroad_ends) or backwards or stuck, off, backwards, stuck, count


def past_barrier(track_pos: Any, r: Any, xp: Any = PY) -> Any:
    """JAX car only: |trackPos| beyond ``r.barrier_track_pos`` (its stand-in for barriers)."""
    return xp.abs(track_pos) > r.barrier_track_pos


__all__ = ["BARRIER_TRACK_POS", "FIELDS", "PY", "RULE_SETS", "EpisodeRules", "check",
           "check_float", "past_barrier", "rules"]
