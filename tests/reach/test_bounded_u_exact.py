"""The U pads of bounded_u checked in exact rational arithmetic, where float rounding shows.

U over γ is the hull over the cells touching γ of [φ_lo(c) − max a·s − b, φ_hi(c) − min a·s − b]
(with lines: of the line's residual, the tighter of the two per cell). The float results are
padded by 1e-9 + 1e-12 of the magnitudes; these tests compute the hull exactly with
fractions.Fraction (on the float inputs as given: bounds, lines, cell boxes, γ) and require the
float U to contain it. The instances cancel: bounds and a·s of ~1e4 whose difference, the
residual, is ~1e-3, so each float operation errs by ~1e-12 while the result's ulp is ~1e-19.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest

from reach.engine.proofs.bounded_u import residual_bounds_from_cells, residual_bounds_from_lines
from reach.systems.taxinet import taxinet
from tests.helpers import to_fractions


def _instances(seed: int, count: int):
    """(system, γ, slope a, intercept b, bounds, lines) with large cancelling magnitudes."""
    system = taxinet((16, 16))
    grid = system.grid
    low, high = np.array(grid.low), np.array(grid.high)
    rng = np.random.default_rng(seed)
    for _ in range(count):
        mid = rng.uniform(low + 0.2 * (high - low), high - 0.2 * (high - low))
        half = rng.uniform(0.1, 2.5, 2) * (high - low) / 16
        gamma = np.stack([mid - half, mid + half], axis=1)
        a = rng.uniform(200, 600, 2) * rng.choice([-1, 1], 2)
        b = float(rng.uniform(-1e4, 1e4))
        cells, leaves = grid.cells_touching(gamma)
        assert not leaves
        bounds, lines = {}, {}
        for k in cells:
            box = grid.box(int(k))
            centre = a @ box.mean(axis=1) + b
            bounds[int(k)] = (float(centre - rng.uniform(0, 1e-3)),
                              float(centre + rng.uniform(0, 1e-3)))
            alpha = a + rng.normal(0, 1e-6, 2)
            beta = b + float(rng.normal(0, 1e-3))
            lines[int(k)] = ((*alpha, beta - 1e-3), (*alpha, beta + 1e-3))
        yield system, gamma, a, b, bounds, lines


def _parts(system, gamma, cells):
    """Exact box(c) ∩ γ per cell, from the float cell boxes and γ."""
    boxes = system.grid.boxes(cells)
    return [[(max(Fraction(float(bx[i, 0])), Fraction(float(gamma[i, 0]))),
              min(Fraction(float(bx[i, 1])), Fraction(float(gamma[i, 1])))) for i in range(2)]
            for bx in boxes]


def _lin_range(coef, part):
    """Exact (min, max) of coef·s over the box part."""
    ends = [(c * lo, c * hi) for c, (lo, hi) in zip(coef, part)]
    return sum((min(e) for e in ends), Fraction(0)), sum((max(e) for e in ends), Fraction(0))


def _exact_const(system, gamma, a, b, bounds):
    """Exact per-cell (lo, hi) of the constant-bounds residual."""
    cells = system.grid.cells_touching(gamma)[0]
    af, bf = to_fractions(a), Fraction(b)
    out = {}
    for k, part in zip(cells, _parts(system, gamma, cells)):
        lmin, lmax = _lin_range(af, part)
        out[int(k)] = (Fraction(bounds[int(k)][0]) - lmax - bf,
                       Fraction(bounds[int(k)][1]) - lmin - bf)
    return out


def _exact_lines(system, gamma, a, b, lines):
    cells = system.grid.cells_touching(gamma)[0]
    af, bf = to_fractions(a), Fraction(b)
    out = {}
    for k, part in zip(cells, _parts(system, gamma, cells)):
        low, upp = (to_fractions(np.asarray(v, float)) for v in lines[int(k)])
        lo = _lin_range(low[:-1] - af, part)[0] + low[-1] - bf
        hi = _lin_range(upp[:-1] - af, part)[1] + upp[-1] - bf
        out[int(k)] = (lo, hi)
    return out


@pytest.mark.parametrize("seed", range(2))
def test_u_from_cell_bounds_contains_the_exact_hull(seed):
    checked = 0
    for system, gamma, a, b, bounds, _ in _instances(seed, 150):
        u = residual_bounds_from_cells(system, gamma, a, b, bounds)
        ex = _exact_const(system, gamma, a, b, bounds)
        lo, hi = min(v[0] for v in ex.values()), max(v[1] for v in ex.values())
        assert Fraction(u[0]) <= lo and Fraction(u[1]) >= hi, (u, float(lo), float(hi))
        checked += 1
    assert checked == 150


@pytest.mark.parametrize("with_bounds", [False, True])
def test_u_from_lines_contains_the_exact_hull(with_bounds):
    for system, gamma, a, b, bounds, lines in _instances(7 + with_bounds, 150):
        u = residual_bounds_from_lines(system, gamma, a, b, lines,
                                       bounds if with_bounds else None)
        ex = _exact_lines(system, gamma, a, b, lines)
        if with_bounds:       # per cell the tighter side of the two: both hold, so does it
            const = _exact_const(system, gamma, a, b, bounds)
            ex = {k: (max(v[0], const[k][0]), min(v[1], const[k][1])) for k, v in ex.items()}
        lo, hi = min(v[0] for v in ex.values()), max(v[1] for v in ex.values())
        assert Fraction(u[0]) <= lo and Fraction(u[1]) >= hi, (u, float(lo), float(hi))
