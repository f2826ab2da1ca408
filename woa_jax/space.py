"""Named hyperparameter search spaces, encoded to the optimiser's unit box [0, 1]^D.

A `SearchSpace` is an ordered mapping name -> dimension. Each dimension maps one coordinate
of the unit box to a value:

- `Uniform(lo, hi)`: linear, value = lo + u * (hi - lo).
- `LogUniform(lo, hi)`: linear in log(value), value = lo * (hi / lo) ** u; needs 0 < lo.
- `Integer(lo, hi)`: the box is cut into hi - lo + 1 equal cells, one per integer, so every
  integer (the end points included) has the same share of the box; encode() returns the
  centre of the value's cell.

`encode` and `decode` work on NumPy arrays (returning NumPy) and on JAX arrays or tracers
(returning JAX arrays, jit- and vmap-able); both take any leading batch shape [..., D].
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp
import numpy as np


def _xp(x: Any):
    """NumPy for NumPy/Python input, jax.numpy for JAX arrays and tracers."""
    return np if isinstance(x, np.ndarray | np.generic | float | int) else jnp


def _finite(name: str, label: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | np.integer | np.floating):
        raise ValueError(f"dimension {name!r}: {label} must be a real number, got {v!r}")
    if not math.isfinite(float(v)):
        raise ValueError(f"dimension {name!r}: {label} must be finite, got {v!r}")
    return float(v)


@dataclass(frozen=True)
class Uniform:
    """A real dimension sampled linearly in [lo, hi]."""

    lo: float
    hi: float

    kind = "uniform"

    def validate(self, name: str) -> None:
        """Raise ValueError naming `name` and the rule when the bounds are bad."""
        lo, hi = _finite(name, "lo", self.lo), _finite(name, "hi", self.hi)
        if not lo < hi:
            raise ValueError(f"dimension {name!r}: needs lo < hi, got lo={lo!r}, hi={hi!r}")

    def to_unit(self, v: Any) -> Any:
        """Value -> unit coordinate."""
        return (v - self.lo) / (self.hi - self.lo)

    def from_unit(self, u: Any) -> Any:
        """Unit coordinate -> value."""
        return self.lo + u * (self.hi - self.lo)


@dataclass(frozen=True)
class LogUniform:
    """A positive real dimension sampled linearly in log-space in [lo, hi]."""

    lo: float
    hi: float

    kind = "log_uniform"

    def validate(self, name: str) -> None:
        """Raise ValueError naming `name` and the rule when the bounds are bad."""
        lo, hi = _finite(name, "lo", self.lo), _finite(name, "hi", self.hi)
        if lo <= 0:
            raise ValueError(
                f"dimension {name!r}: a log-uniform dimension needs lo > 0, got lo={lo!r}"
            )
        if not lo < hi:
            raise ValueError(f"dimension {name!r}: needs lo < hi, got lo={lo!r}, hi={hi!r}")

    def to_unit(self, v: Any) -> Any:
        """Value -> unit coordinate."""
        xp = _xp(v)
        return (xp.log(v) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))

    def from_unit(self, u: Any) -> Any:
        """Unit coordinate -> value."""
        xp = _xp(u)
        return xp.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))


@dataclass(frozen=True)
class Integer:
    """An integer dimension in [lo, hi], both ends included, each integer an equal cell."""

    lo: int
    hi: int

    kind = "integer"

    def validate(self, name: str) -> None:
        """Raise ValueError naming `name` and the rule when the bounds are bad."""
        for label, v in (("lo", self.lo), ("hi", self.hi)):
            f = _finite(name, label, v)
            if not f.is_integer():
                raise ValueError(
                    f"dimension {name!r}: an integer dimension needs integer bounds, "
                    f"got {label}={v!r}"
                )
        if not self.lo < self.hi:
            raise ValueError(
                f"dimension {name!r}: needs lo < hi, got lo={self.lo!r}, hi={self.hi!r}"
            )

    @property
    def n_cells(self) -> int:
        """Number of integers in [lo, hi]."""
        return int(self.hi) - int(self.lo) + 1

    def to_unit(self, v: Any) -> Any:
        """Value -> centre of its cell in the unit interval."""
        return (v - int(self.lo) + 0.5) / self.n_cells

    def from_unit(self, u: Any) -> Any:
        """Unit coordinate -> integer (int32), u = 1 maps to hi."""
        xp = _xp(u)
        cell = xp.clip(xp.floor(u * self.n_cells), 0, self.n_cells - 1)
        return (cell + int(self.lo)).astype(xp.int32)


Dimension = Uniform | LogUniform | Integer


class SearchSpace:
    """An ordered set of named dimensions, encoded to the unit box [0, 1]^D.

    Args:
        dims: mapping name -> `Uniform` | `LogUniform` | `Integer`, in order.

    Raises:
        ValueError: a bad bound (naming the dimension and the rule) or an empty space.
    """

    def __init__(self, dims: Mapping[str, Dimension]):
        if not dims:
            raise ValueError("a SearchSpace needs at least one dimension")
        for name, dim in dims.items():
            if not isinstance(dim, Uniform | LogUniform | Integer):
                raise ValueError(
                    f"dimension {name!r}: must be Uniform, LogUniform or Integer, got {dim!r}"
                )
            dim.validate(name)
        self.dims: dict[str, Dimension] = dict(dims)

    @property
    def names(self) -> tuple[str, ...]:
        """Dimension names in box order."""
        return tuple(self.dims)

    @property
    def n_dims(self) -> int:
        """Number of dimensions D."""
        return len(self.dims)

    def __len__(self) -> int:
        return len(self.dims)

    def __repr__(self) -> str:
        inner = ", ".join(f"{k!r}: {v!r}" for k, v in self.dims.items())
        return f"SearchSpace({{{inner}}})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, SearchSpace) and self.describe() == other.describe()

    def __hash__(self) -> int:
        return hash(repr(self))

    def describe(self) -> list[dict]:
        """JSON-ready description: one {name, kind, lo, hi} per dimension, in order."""
        return [
            {"name": n, "kind": d.kind, "lo": d.lo, "hi": d.hi} for n, d in self.dims.items()
        ]

    def encode(self, values: Mapping[str, Any]) -> Any:
        """Named values (each [...]) -> unit-box array [..., D] (NumPy in, NumPy out)."""
        missing = [n for n in self.names if n not in values]
        if missing:
            raise ValueError(f"encode: missing values for {missing}; needs {list(self.names)}")
        cols = []
        for n, d in self.dims.items():
            v = values[n]
            if not isinstance(v, jnp.ndarray):
                v = np.asarray(v, dtype=np.float64)
            cols.append(d.to_unit(v))
        xp = jnp if any(isinstance(c, jnp.ndarray) for c in cols) else np
        return xp.stack(cols, axis=-1)

    def decode(self, unit: Any) -> dict[str, Any]:
        """Unit-box array [..., D] -> dict name -> values [...] (Integer dims as int32).

        Coordinates are clipped to [0, 1] first. Traceable under jit/vmap for JAX input.
        """
        xp = _xp(unit)
        if xp is np:
            unit = np.asarray(unit)
        if unit.shape[-1] != self.n_dims:
            raise ValueError(
                f"decode: last axis must have {self.n_dims} entries ({list(self.names)}), "
                f"got shape {tuple(unit.shape)}"
            )
        unit = xp.clip(unit, 0.0, 1.0)
        return {n: d.from_unit(unit[..., i]) for i, (n, d) in enumerate(self.dims.items())}

    def bounds_check(self, values: Mapping[str, Any]) -> None:
        """Raise ValueError naming the first dimension whose value lies outside [lo, hi]."""
        for n, d in self.dims.items():
            if n not in values:
                raise ValueError(f"bounds_check: missing value for {n!r}")
            v = np.asarray(values[n], dtype=np.float64)
            if not np.all(np.isfinite(v)) or np.any(v < d.lo) or np.any(v > d.hi):
                raise ValueError(
                    f"dimension {n!r}: value {values[n]!r} outside its bounds "
                    f"[{d.lo!r}, {d.hi!r}]"
                )
            if isinstance(d, Integer) and not np.all(v == np.round(v)):
                raise ValueError(f"dimension {n!r}: value {values[n]!r} must be an integer")

    def at_bound(self, unit: Any, tol: float = 0.01) -> dict[str, bool]:
        """Per dimension: does the unit-box point lie within `tol` (1 %) of a bound?"""
        u = np.asarray(unit, dtype=np.float64)
        return {n: bool(u[i] <= tol or u[i] >= 1.0 - tol) for i, n in enumerate(self.names)}

    def bound_share(self, unit: Any, tol: float = 0.01) -> dict[str, dict[str, float]]:
        """Per dimension: the share of points [..., D] within `tol` of its lower and upper bound.

        The same test as `at_bound` (u <= tol, u >= 1 - tol), over every point; a uniform
        search puts `tol` (1 %) of its points at each bound.
        """
        u = np.asarray(unit, dtype=np.float64).reshape(-1, self.n_dims)
        if u.shape[0] == 0:
            raise ValueError("bound_share: needs at least one point")
        return {n: {"lower": float(np.mean(u[:, i] <= tol)),
                    "upper": float(np.mean(u[:, i] >= 1.0 - tol))}
                for i, n in enumerate(self.names)}
