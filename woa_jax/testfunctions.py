"""The 23 classic benchmark functions of the WOA paper (F1-F23), in JAX, all to be minimised.

Definitions, bounds and dimensions follow the authors' reference code
(Get_Functions_details.m): F1-F13 in 30 dimensions, F14-F23 fixed-dimension. Every function
takes x of shape [..., D] and returns [...]; F7 adds uniform noise and needs a key.

    tf = FUNCTIONS["F9"]; tf(x)            # x: [N, 30]
    tf = get("F7"); tf(x, key)
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np


def _ufun(x, a, k, m):
    """Penalty term of F12/F13 (reference Ufun)."""
    return k * ((x - a) ** m) * (x > a) + k * ((-x - a) ** m) * (x < -a)


def f1(x):
    """Sphere."""
    return jnp.sum(x**2, axis=-1)


def f2(x):
    """Schwefel 2.22: sum |x| + prod |x|."""
    return jnp.sum(jnp.abs(x), axis=-1) + jnp.prod(jnp.abs(x), axis=-1)


def f3(x):
    """Schwefel 1.2: sum of squared prefix sums."""
    return jnp.sum(jnp.cumsum(x, axis=-1) ** 2, axis=-1)


def f4(x):
    """Schwefel 2.21: max |x|."""
    return jnp.max(jnp.abs(x), axis=-1)


def f5(x):
    """Rosenbrock."""
    a, b = x[..., :-1], x[..., 1:]
    return jnp.sum(100.0 * (b - a**2) ** 2 + (a - 1.0) ** 2, axis=-1)


def f6(x):
    """Step (reference form: sum |x + 0.5|^2, no floor)."""
    return jnp.sum(jnp.abs(x + 0.5) ** 2, axis=-1)


def f7(x, key):
    """Quartic with uniform noise in [0, 1): sum i x_i^4 + rand."""
    i = jnp.arange(1, x.shape[-1] + 1, dtype=x.dtype)
    return jnp.sum(i * x**4, axis=-1) + jax.random.uniform(key, x.shape[:-1], x.dtype)


def f8(x):
    """Schwefel 2.26: sum -x sin(sqrt|x|)."""
    return jnp.sum(-x * jnp.sin(jnp.sqrt(jnp.abs(x))), axis=-1)


def f9(x):
    """Rastrigin."""
    d = x.shape[-1]
    return jnp.sum(x**2 - 10.0 * jnp.cos(2.0 * jnp.pi * x), axis=-1) + 10.0 * d


def f10(x):
    """Ackley."""
    d = x.shape[-1]
    return (
        -20.0 * jnp.exp(-0.2 * jnp.sqrt(jnp.sum(x**2, axis=-1) / d))
        - jnp.exp(jnp.sum(jnp.cos(2.0 * jnp.pi * x), axis=-1) / d)
        + 20.0
        + math.e
    )


def f11(x):
    """Griewank."""
    i = jnp.arange(1, x.shape[-1] + 1, dtype=x.dtype)
    return jnp.sum(x**2, axis=-1) / 4000.0 - jnp.prod(jnp.cos(x / jnp.sqrt(i)), axis=-1) + 1.0


def f12(x):
    """Generalized penalized function 1."""
    d = x.shape[-1]
    y = 1.0 + (x + 1.0) / 4.0
    inner = jnp.sum((y[..., :-1] - 1.0) ** 2 * (1.0 + 10.0 * jnp.sin(jnp.pi * y[..., 1:]) ** 2), -1)
    core = 10.0 * jnp.sin(jnp.pi * y[..., 0]) ** 2 + inner + (y[..., -1] - 1.0) ** 2
    return (jnp.pi / d) * core + jnp.sum(_ufun(x, 10.0, 100.0, 4), axis=-1)


def f13(x):
    """Generalized penalized function 2."""
    inner = jnp.sum(
        (x[..., :-1] - 1.0) ** 2 * (1.0 + jnp.sin(3.0 * jnp.pi * x[..., 1:]) ** 2), axis=-1
    )
    last = (x[..., -1] - 1.0) ** 2 * (1.0 + jnp.sin(2.0 * jnp.pi * x[..., -1]) ** 2)
    core = jnp.sin(3.0 * jnp.pi * x[..., 0]) ** 2 + inner + last
    return 0.1 * core + jnp.sum(_ufun(x, 5.0, 100.0, 4), axis=-1)


_FOX = np.array([-32.0, -16.0, 0.0, 16.0, 32.0])
_A_S = np.stack([np.tile(_FOX, 5), np.repeat(_FOX, 5)])  # [2, 25]


def f14(x):
    """Shekel's foxholes (De Jong 5)."""
    b = jnp.sum((x[..., :, None] - _A_S) ** 6, axis=-2)  # [..., 25]
    j = jnp.arange(1, 26, dtype=x.dtype)
    return 1.0 / (1.0 / 500.0 + jnp.sum(1.0 / (j + b), axis=-1))


_A_K = np.array([0.1957, 0.1947, 0.1735, 0.16, 0.0844, 0.0627, 0.0456, 0.0342, 0.0323, 0.0235,
                 0.0246])
_B_K = 1.0 / np.array([0.25, 0.5, 1, 2, 4, 6, 8, 10, 12, 14, 16])


def f15(x):
    """Kowalik."""
    x1, x2, x3, x4 = (x[..., i, None] for i in range(4))
    model = x1 * (_B_K**2 + x2 * _B_K) / (_B_K**2 + x3 * _B_K + x4)
    return jnp.sum((_A_K - model) ** 2, axis=-1)


def f16(x):
    """Six-hump camel back."""
    a, b = x[..., 0], x[..., 1]
    return 4 * a**2 - 2.1 * a**4 + a**6 / 3 + a * b - 4 * b**2 + 4 * b**4


def f17(x):
    """Branin."""
    a, b = x[..., 0], x[..., 1]
    return (
        (b - a**2 * 5.1 / (4 * jnp.pi**2) + 5 / jnp.pi * a - 6) ** 2
        + 10 * (1 - 1 / (8 * jnp.pi)) * jnp.cos(a)
        + 10
    )


def f18(x):
    """Goldstein-Price."""
    a, b = x[..., 0], x[..., 1]
    t1 = 1 + (a + b + 1) ** 2 * (19 - 14 * a + 3 * a**2 - 14 * b + 6 * a * b + 3 * b**2)
    t2 = 30 + (2 * a - 3 * b) ** 2 * (18 - 32 * a + 12 * a**2 + 48 * b - 36 * a * b + 27 * b**2)
    return t1 * t2


_C_H = np.array([1.0, 1.2, 3.0, 3.2])
_A_H3 = np.array([[3, 10, 30], [0.1, 10, 35], [3, 10, 30], [0.1, 10, 35]])
_P_H3 = np.array([[0.3689, 0.117, 0.2673], [0.4699, 0.4387, 0.747], [0.1091, 0.8732, 0.5547],
                  [0.03815, 0.5743, 0.8828]])
_A_H6 = np.array([[10, 3, 17, 3.5, 1.7, 8], [0.05, 10, 17, 0.1, 8, 14],
                  [3, 3.5, 1.7, 10, 17, 8], [17, 8, 0.05, 10, 0.1, 14]])
_P_H6 = np.array([[0.1312, 0.1696, 0.5569, 0.0124, 0.8283, 0.5886],
                  [0.2329, 0.4135, 0.8307, 0.3736, 0.1004, 0.9991],
                  [0.2348, 0.1415, 0.3522, 0.2883, 0.3047, 0.6650],
                  [0.4047, 0.8828, 0.8732, 0.5743, 0.1091, 0.0381]])


def _hartmann(x, a, p):
    e = jnp.sum(a * (x[..., None, :] - p) ** 2, axis=-1)  # [..., 4]
    return -jnp.sum(_C_H * jnp.exp(-e), axis=-1)


def f19(x):
    """Hartmann 3-D."""
    return _hartmann(x, _A_H3, _P_H3)


def f20(x):
    """Hartmann 6-D."""
    return _hartmann(x, _A_H6, _P_H6)


_A_SH = np.array([[4, 4, 4, 4], [1, 1, 1, 1], [8, 8, 8, 8], [6, 6, 6, 6], [3, 7, 3, 7],
                  [2, 9, 2, 9], [5, 5, 3, 3], [8, 1, 8, 1], [6, 2, 6, 2], [7, 3.6, 7, 3.6]])
_C_SH = np.array([0.1, 0.2, 0.2, 0.4, 0.4, 0.6, 0.3, 0.7, 0.5, 0.5])


def _shekel(x, m):
    d2 = jnp.sum((x[..., None, :] - _A_SH[:m]) ** 2, axis=-1)  # [..., m]
    return -jnp.sum(1.0 / (d2 + _C_SH[:m]), axis=-1)


def f21(x):
    """Shekel 5."""
    return _shekel(x, 5)


def f22(x):
    """Shekel 7."""
    return _shekel(x, 7)


def f23(x):
    """Shekel 10."""
    return _shekel(x, 10)


@dataclass(frozen=True)
class TestFunction:
    """A benchmark function with its reference bounds, dimension and known minimum."""

    name: str
    fn: Callable
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    optimum: float
    noisy: bool = False

    __test__ = False  # not a pytest class

    @property
    def dim(self) -> int:
        """Number of dimensions."""
        return len(self.lower)

    def __call__(self, x, key: jax.Array | None = None):
        """Evaluate at x [..., D]; `key` is required for the noisy F7 and ignored otherwise."""
        if self.noisy:
            if key is None:
                raise ValueError(f"{self.name} is noisy: pass a PRNG key")
            return self.fn(x, key)
        return self.fn(x)


def _tf(name, fn, lo, hi, dim, opt, noisy=False) -> TestFunction:
    lo = lo if isinstance(lo, tuple) else (float(lo),) * dim
    hi = hi if isinstance(hi, tuple) else (float(hi),) * dim
    return TestFunction(name, fn, lo, hi, opt, noisy)


FUNCTIONS: dict[str, TestFunction] = {
    t.name: t
    for t in (
        _tf("F1", f1, -100, 100, 30, 0.0),
        _tf("F2", f2, -10, 10, 30, 0.0),
        _tf("F3", f3, -100, 100, 30, 0.0),
        _tf("F4", f4, -100, 100, 30, 0.0),
        _tf("F5", f5, -30, 30, 30, 0.0),
        _tf("F6", f6, -100, 100, 30, 0.0),
        _tf("F7", f7, -1.28, 1.28, 30, 0.0, noisy=True),
        _tf("F8", f8, -500, 500, 30, -418.9829 * 30),
        _tf("F9", f9, -5.12, 5.12, 30, 0.0),
        _tf("F10", f10, -32, 32, 30, 0.0),
        _tf("F11", f11, -600, 600, 30, 0.0),
        _tf("F12", f12, -50, 50, 30, 0.0),
        _tf("F13", f13, -50, 50, 30, 0.0),
        _tf("F14", f14, -65.536, 65.536, 2, 0.998004),
        _tf("F15", f15, -5, 5, 4, 0.00030749),
        _tf("F16", f16, -5, 5, 2, -1.0316285),
        _tf("F17", f17, (-5.0, 0.0), (10.0, 15.0), 2, 0.397887),
        _tf("F18", f18, -2, 2, 2, 3.0),
        _tf("F19", f19, 0, 1, 3, -3.86278),
        _tf("F20", f20, 0, 1, 6, -3.32237),
        _tf("F21", f21, 0, 10, 4, -10.1532),
        _tf("F22", f22, 0, 10, 4, -10.4029),
        _tf("F23", f23, 0, 10, 4, -10.5364),
    )
}


def get(name: str) -> TestFunction:
    """The benchmark function `name` ("F1" .. "F23").

    Raises:
        ValueError: unknown name (listing the allowed ones).
    """
    if name not in FUNCTIONS:
        raise ValueError(f"unknown test function {name!r}; allowed: {list(FUNCTIONS)}")
    return FUNCTIONS[name]


# Shifted and rotated F1-F13 (CEC style): the optimum moved to a random point of the box.

ARGMIN = {"F5": 1.0, "F6": -0.5, "F12": -1.0, "F13": 1.0}  # the rest: the origin
SHIFTABLE = tuple(f"F{i}" for i in range(1, 14) if i != 8)
NOT_SHIFTABLE = {
    "F8": "its minimum (420.97 per coordinate, near the upper bound) is the box's only: "
          "outside [-500, 500] the function is unbounded below, so a shift would move lower "
          "values into the box",
}
SHIFT_MARGIN = 0.1  # the optimum is drawn in the inner 80 % of each range (as CEC 2013)


@dataclass(frozen=True)
class ShiftedFunction:
    """`base` evaluated at z = R (x - shift) + argmin: its optimum moved to x = `shift`.

    Its minimum value is the base function's (`optimum`), reached at `shift`; with a
    rotation R (orthogonal, Haar-random) the function is no longer separable. The box,
    dimension and noise are the base function's.
    """

    base: TestFunction
    shift: np.ndarray  # f64[D]: where the optimum lies (inside the box)
    rotation: np.ndarray | None  # f64[D, D] orthogonal, or None (shift only)

    __test__ = False

    @property
    def name(self) -> str:
        """E.g. "F9-shifted" or "F9-shifted-rotated"."""
        return self.base.name + ("-shifted-rotated" if self.rotation is not None else "-shifted")

    @property
    def lower(self) -> tuple[float, ...]:
        """The base function's lower bounds."""
        return self.base.lower

    @property
    def upper(self) -> tuple[float, ...]:
        """The base function's upper bounds."""
        return self.base.upper

    @property
    def optimum(self) -> float:
        """The minimum value (the base function's), at x = shift."""
        return self.base.optimum

    @property
    def dim(self) -> int:
        """Number of dimensions."""
        return self.base.dim

    @property
    def noisy(self) -> bool:
        """True for F7 (needs a key)."""
        return self.base.noisy

    def __call__(self, x, key: jax.Array | None = None):
        """Evaluate at x [..., D] (a key for the noisy F7)."""
        return shifted_eval(self.base, x, self.shift, self.rotation, key)


def shifted_eval(base: TestFunction, x, shift, rotation=None, key: jax.Array | None = None):
    """`base` at z = rotation @ (x - shift) + argmin (rotation None: the identity); jittable."""
    y = x - jnp.asarray(shift, x.dtype)
    if rotation is not None:
        y = y @ jnp.asarray(rotation, x.dtype).T
    return base(y + ARGMIN.get(base.name, 0.0), key)


def random_rotation(rng: np.random.Generator, d: int) -> np.ndarray:
    """A Haar-random orthogonal [d, d] matrix (QR of a Gaussian matrix, signs fixed)."""
    q, r = np.linalg.qr(rng.standard_normal((d, d)))
    return q * np.sign(np.diag(r))


def shifted(name: str, seed: int, rotate: bool = True) -> ShiftedFunction:
    """F`name` with its optimum at a random point of the box's inner 80 % (one per seed).

    The optimum and the rotation are drawn from NumPy's generator seeded with (14, seed),
    so a seed gives the same problem everywhere.

    Raises:
        ValueError: a name outside SHIFTABLE (the message says why F8 and F14-F23 are).
    """
    if name in NOT_SHIFTABLE:
        raise ValueError(f"{name} has no shifted form: {NOT_SHIFTABLE[name]}")
    if name not in SHIFTABLE:
        raise ValueError(f"shifted functions exist for {list(SHIFTABLE)} (the 30-D F1-F13 "
                         f"but F8), got {name!r}")
    base = get(name)
    rng = np.random.default_rng([14, int(seed)])
    lo, hi = np.asarray(base.lower), np.asarray(base.upper)
    w = hi - lo
    shift = rng.uniform(lo + SHIFT_MARGIN * w, hi - SHIFT_MARGIN * w)
    rotation = random_rotation(rng, base.dim) if rotate else None
    return ShiftedFunction(base, shift, rotation)
