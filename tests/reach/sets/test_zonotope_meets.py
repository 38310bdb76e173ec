"""Zonotope against boxes: a box that meets the set is never called missed, and in 2-D the test
is exact (checked against an LP, an independent method), so successors from the set are sound."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import linprog

from reach.engine.reach_step.successors import successor_cells
from reach.sets.zonotope import Zonotope
from reach.systems.grid import Grid


def _meets_lp(z: Zonotope, box: np.ndarray, widen: float = 0.0) -> bool:
    """LP feasibility: some β in [-1, 1]^m with c + Gβ in the (widened) box."""
    g, m = z.generators, z.n_generators
    a = np.concatenate([g, -g])
    b = np.concatenate([box[:, 1] + widen - z.center, -(box[:, 0] - widen - z.center)])
    res = linprog(np.zeros(m), A_ub=a, b_ub=b, bounds=[(-1, 1)] * m, method="highs")
    return res.status == 0


def _random_case(rng: np.random.Generator, n: int) -> tuple[Zonotope, np.ndarray]:
    m = int(rng.integers(1, 12))
    z = Zonotope(rng.normal(0, 1, n), rng.normal(0, 1, (n, m)) * rng.uniform(0, 1, m))
    lo = z.center + rng.normal(0, 1.5, n)
    boxes = np.stack([lo, lo + rng.uniform(0.05, 1.0, n)], axis=1)
    return z, boxes


def test_2d_test_is_exact_against_lp():
    rng = np.random.default_rng(1)
    missed = met = 0
    for _ in range(400):
        z, box = _random_case(rng, 2)
        got = bool(z.meets_boxes(box[None])[0])
        if _meets_lp(z, box):
            assert got, "a box the set meets was called missed"
            met += 1
        else:
            # exact up to the rounding slack: missed unless the LP meets a hair-wider box
            assert not got or _meets_lp(z, box, widen=1e-9)
            missed += not got
    assert met > 50 and missed > 50     # both outcomes exercised


@pytest.mark.parametrize("n", [1, 3, 4])
def test_other_dimensions_are_the_box_test(n):
    rng = np.random.default_rng(n)
    for _ in range(100):
        z, box = _random_case(rng, n)
        zb = z.box()
        box_meets = bool(np.all(zb[:, 0] <= box[:, 1]) and np.all(box[:, 0] <= zb[:, 1]))
        assert bool(z.meets_boxes(box[None])[0]) == box_meets
        if _meets_lp(z, box):
            assert box_meets


def _cell_of(grid: Grid, y: np.ndarray) -> int:
    idx = np.minimum(np.floor((y - np.array(grid.low)) / grid.widths), np.array(grid.shape) - 1)
    return grid.flat_of(tuple(int(v) for v in idx))


def _points(z: Zonotope, rng: np.random.Generator, k: int) -> np.ndarray:
    beta = rng.choice([-1.0, 1.0], size=(k, z.n_generators))       # vertices
    beta[: k // 2] = rng.uniform(-1, 1, (k // 2, z.n_generators))  # and interior points
    return z.center + beta @ z.generators.T


def _misses(grid: Grid, cells: list[int], z: Zonotope, rng: np.random.Generator) -> int:
    """Points of z inside the grid whose cell is not listed."""
    listed = set(cells)
    pts = [y for y in _points(z, rng, 4000)
           if np.all(y >= grid.low) and np.all(y <= grid.high)]
    return sum(_cell_of(grid, y) not in listed for y in pts)


def test_successors_from_set_hold_every_point_and_drop_box_corners():
    grid = Grid((-10.0, -30.0), (10.0, 30.0), (128, 128))
    rng = np.random.default_rng(2)
    fewer = 0
    for _ in range(40):
        # sheared like a one-step TaxiNet set: long along a diagonal, thin across it
        c = np.array([rng.uniform(-8, 8), rng.uniform(-25, 25)])
        g = np.array([[1.5, 0.05, 0.02], [rng.choice([-1, 1]) * 4.0, 0.1, 0.3]])
        g = g * rng.uniform(0.3, 1.0, 3)
        z = Zonotope(c, g)
        cells, leaves = successor_cells(grid, z, z.box())
        box_cells, box_leaves = grid.cells_touching(z.box())
        assert set(cells) <= set(box_cells) and leaves == box_leaves
        assert _misses(grid, cells, z, rng) == 0
        fewer += len(cells) < len(box_cells)
        assert successor_cells(grid, z, z.box(), from_set=False) == (box_cells, box_leaves)
    assert fewer >= 30


def test_a_shrunk_set_is_caught():
    # planted bug: successors read from the set with 10 % shorter generators lose cells that
    # points of the true set lie in, and the point check finds them
    grid = Grid((-10.0, -30.0), (10.0, 30.0), (128, 128))
    rng = np.random.default_rng(3)
    z = Zonotope(np.array([1.0, 2.0]), np.array([[1.5, 0.05], [4.0, 0.2]]))
    small = Zonotope(z.center, 0.9 * z.generators)
    cells, _ = successor_cells(grid, small, small.box())
    assert _misses(grid, cells, z, rng) > 0


def test_bad_boxes_shape_is_an_error():
    z = Zonotope(np.zeros(2), np.eye(2))
    with pytest.raises(ValueError, match="meets_boxes"):
        z.meets_boxes(np.zeros((3, 3, 2)))


def test_boxes_touching_a_vertex_meet_even_with_cancellation():
    # near the origin, with nearly parallel generators (the sums cancel): a box overlapping a
    # vertex of Z by 1e-12 of its magnitude, from any side, must meet Z
    rng = np.random.default_rng(4)
    for _ in range(300):
        m = int(rng.integers(2, 40))
        base = rng.normal(0, 1, 2)
        g = base[:, None] * rng.uniform(0.1, 1, m) + rng.normal(0, 1e-9, (2, m))
        z = Zonotope(rng.normal(0, 1e-6, 2), g)
        beta = rng.choice([-1.0, 1.0], m)
        v = z.center + g @ beta
        pad = 1e-12 * (1 + np.abs(v))
        corner = rng.choice([0, 1], 2)
        w = rng.uniform(0.01, 1, 2)
        lo = np.where(corner == 0, v - pad, v - w)
        hi = np.where(corner == 0, v + w, v + pad)
        assert z.meets_boxes(np.stack([lo, hi], axis=1)[None])[0]
