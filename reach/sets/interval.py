"""Boxes (interval vectors) with outward-rounded arithmetic, in float64.

Used by the reach engine for the Lagrange remainder of the abstraction error (Althoff et al.
2008, eq. (8)) and for the boxes that reach sets are checked against (the paper's γ test).

Why sound: IEEE-754 addition, subtraction and multiplication are correctly rounded (error at
most half an ulp), so moving each computed lower end one ulp down and each upper end one ulp
up (``np.nextafter``) encloses the exact real result. Functions that are not correctly rounded
(``sin``, ``tan`` of libm) are widened by :data:`TRANSCENDENTAL_REL_EPS` relative, far more than
the few ulps any libm promises.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach.sets.rounding import TINY as _TINY

__all__ = ["Interval", "TRANSCENDENTAL_REL_EPS", "round_down", "round_up", "widen_relative"]

#: Relative widening of libm results (about 450 ulps; libm errors are below 4 ulps).
TRANSCENDENTAL_REL_EPS = 1e-13


def round_down(x: np.ndarray | float) -> np.ndarray:
    """One ulp towards -inf: encloses the exact value of one correctly rounded operation."""
    return np.nextafter(x, -np.inf)


def round_up(x: np.ndarray | float) -> np.ndarray:
    """One ulp towards +inf."""
    return np.nextafter(x, np.inf)


def widen_relative(lo: np.ndarray, hi: np.ndarray, rel: float = TRANSCENDENTAL_REL_EPS
                   ) -> tuple[np.ndarray, np.ndarray]:
    """[lo, hi] widened by ``rel`` times the magnitude of each end (plus a denormal floor)."""
    return lo - (rel * np.abs(lo) + _TINY), hi + (rel * np.abs(hi) + _TINY)


@dataclass(frozen=True, eq=False)
class Interval:
    """A box [lo, hi] (arrays of the same shape); operations round outward."""

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        lo = np.asarray(self.lo, dtype=float)
        hi = np.asarray(self.hi, dtype=float)
        if lo.shape != hi.shape:
            raise ValueError(f"Interval: lo shape {lo.shape} != hi shape {hi.shape}")
        if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
            raise ValueError("Interval: NaN bound")
        if np.any(lo > hi):
            raise ValueError(f"Interval: lo > hi ({lo} > {hi})")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @classmethod
    def from_box(cls, box: np.ndarray) -> Interval:
        """From an (n, 2) array of [lo, hi] rows."""
        box = np.asarray(box, dtype=float)
        return cls(box[..., 0], box[..., 1])

    @classmethod
    def point(cls, x: np.ndarray | float) -> Interval:
        """The degenerate interval [x, x]."""
        x = np.asarray(x, dtype=float)
        return cls(x, x.copy())

    def to_box(self) -> np.ndarray:
        """(…, 2) array of [lo, hi]."""
        return np.stack([self.lo, self.hi], axis=-1)

    @property
    def mid(self) -> np.ndarray:
        """Midpoint (rounded to nearest; not an enclosure)."""
        return 0.5 * (self.lo + self.hi)

    @property
    def rad(self) -> np.ndarray:
        """An upper bound of the radius: the box mid ± rad contains [lo, hi]."""
        m = self.mid
        return round_up(np.maximum(round_up(self.hi - m), round_up(m - self.lo)))

    @property
    def width(self) -> np.ndarray:
        """hi - lo rounded up."""
        return round_up(self.hi - self.lo)

    def __add__(self, other: Interval | float | np.ndarray) -> Interval:
        o = _as_interval(other)
        return Interval(round_down(self.lo + o.lo), round_up(self.hi + o.hi))

    __radd__ = __add__

    def __neg__(self) -> Interval:
        return Interval(-self.hi, -self.lo)

    def __sub__(self, other: Interval | float | np.ndarray) -> Interval:
        o = _as_interval(other)
        return Interval(round_down(self.lo - o.hi), round_up(self.hi - o.lo))

    def __rsub__(self, other: Interval | float | np.ndarray) -> Interval:
        return _as_interval(other) - self

    def __mul__(self, other: Interval | float | np.ndarray) -> Interval:
        o = _as_interval(other)
        p = np.stack([self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi])
        return Interval(round_down(p.min(axis=0)), round_up(p.max(axis=0)))

    __rmul__ = __mul__

    def square(self) -> Interval:
        """{x² : x in self}: tighter than self * self (lower end 0 when 0 is inside)."""
        a, b = self.lo * self.lo, self.hi * self.hi
        hi = round_up(np.maximum(a, b))
        lo = np.where((self.lo <= 0) & (self.hi >= 0), 0.0, round_down(np.minimum(a, b)))
        return Interval(lo, hi)

    def hull(self, other: Interval) -> Interval:
        """Smallest box containing both."""
        return Interval(np.minimum(self.lo, other.lo), np.maximum(self.hi, other.hi))

    def contains(self, other: Interval) -> bool:
        """True if other ⊆ self (closed)."""
        return bool(np.all(self.lo <= other.lo) and np.all(other.hi <= self.hi))

    def contains_point(self, x: np.ndarray) -> bool:
        """True if the point x lies in the box."""
        x = np.asarray(x, dtype=float)
        return bool(np.all(self.lo <= x) and np.all(x <= self.hi))


def _as_interval(x: Interval | float | np.ndarray) -> Interval:
    """Promote a number or array to a degenerate interval."""
    return x if isinstance(x, Interval) else Interval.point(x)
