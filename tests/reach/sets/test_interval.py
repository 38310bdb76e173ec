"""Interval arithmetic encloses the exact results (checked with fractions) and rounds outward."""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from reach.sets.interval import Interval, round_down, round_up


def _rand_intervals(rng: np.random.Generator, n: int) -> Interval:
    a = rng.normal(0, 10, n) * 10.0 ** rng.integers(-8, 8, n)
    b = a + np.abs(rng.normal(0, 1, n)) * 10.0 ** rng.integers(-8, 3, n)
    return Interval(a, b)


@pytest.mark.parametrize("op", ["add", "sub", "mul"])
def test_operations_enclose_exact_results(op):
    rng = np.random.default_rng(1)
    x, y = _rand_intervals(rng, 300), _rand_intervals(rng, 300)
    z = {"add": x + y, "sub": x - y, "mul": x * y}[op]
    for i in range(300):
        for xv in (x.lo[i], x.hi[i]):
            for yv in (y.lo[i], y.hi[i]):
                fx, fy = Fraction(float(xv)), Fraction(float(yv))
                exact = {"add": fx + fy, "sub": fx - fy, "mul": fx * fy}[op]
                assert Fraction(float(z.lo[i])) <= exact <= Fraction(float(z.hi[i]))


def test_rounding_is_strictly_outward():
    x = Interval(np.array([0.1]), np.array([0.2]))
    y = Interval(np.array([0.2]), np.array([0.3]))
    z = x + y
    assert z.lo[0] < 0.1 + 0.2 and z.hi[0] > 0.2 + 0.3
    assert round_down(1.0) < 1.0 < round_up(1.0)


def test_square_is_tighter_than_product_and_sound():
    x = Interval(np.array([-2.0, 1.0, -3.0]), np.array([1.0, 2.0, -1.0]))
    sq = x.square()
    assert sq.lo[0] == 0.0 and sq.hi[0] >= 4.0
    assert sq.lo[1] <= 1.0 and sq.hi[1] >= 4.0
    assert sq.lo[2] <= 1.0 and sq.hi[2] >= 9.0
    assert (x * x).lo[0] < 0.0  # the naive product loses the sign


def test_hull_contains_and_box_round_trip():
    a = Interval.from_box(np.array([[0.0, 1.0], [2.0, 3.0]]))
    b = Interval.from_box(np.array([[0.5, 4.0], [1.0, 2.5]]))
    h = a.hull(b)
    assert h.contains(a) and h.contains(b) and not a.contains(b)
    assert np.array_equal(h.to_box(), [[0.0, 4.0], [1.0, 3.0]])
    assert h.contains_point(np.array([3.9, 1.1])) and not h.contains_point(np.array([4.1, 2.0]))
    m, r = a.mid, a.rad
    assert np.all(m - r <= a.lo) and np.all(m + r >= a.hi)


def test_invalid_intervals_are_rejected():
    with pytest.raises(ValueError, match="lo > hi"):
        Interval(np.array([1.0]), np.array([0.0]))
    with pytest.raises(ValueError, match="NaN"):
        Interval(np.array([np.nan]), np.array([0.0]))
    with pytest.raises(ValueError, match="shape"):
        Interval(np.zeros(2), np.zeros(3))
