"""Cell ids, specs and successor lookup on the grid."""
from __future__ import annotations

import numpy as np
import pytest

from checker.errors import InputError
from reach.systems import parse_cell_id, parse_cell_spec, taxinet


def test_ids_both_spellings():
    g = taxinet().grid
    assert parse_cell_id("cell_123", g) == 123
    assert parse_cell_id("cell_0_123", g) == 123
    assert parse_cell_id("cell_1_0", g) == 128
    assert g.index_of(128 * 10 + 10) == (10, 10)


def test_spec_ranges_and_lists():
    g = taxinet().grid
    assert parse_cell_spec("all", g) == list(range(16384))
    assert parse_cell_spec("0-3,cell_7,cell_1_0", g) == [0, 1, 2, 3, 7, 128]


@pytest.mark.parametrize("bad", ["cell_16384", "cell_x", "cell_128_0", "5-2", ""])
def test_bad_ids(bad):
    with pytest.raises(InputError):
        parse_cell_spec(bad, taxinet().grid)


def test_box_and_touching_cells_cover_every_point():
    g = taxinet((8, 8)).grid
    rng = np.random.default_rng(0)
    for _ in range(200):
        c = rng.uniform([-11, -33], [11, 33])
        w = rng.uniform(0, 4, 2)
        box = np.stack([c - w, c + w], axis=1)
        cells, leaves = g.cells_touching(box)
        pts = rng.uniform(box[:, 0], box[:, 1], (100, 2))
        inside = np.all((pts >= g.low) & (pts <= g.high), axis=1)
        if np.any(~inside):
            assert leaves  # a box with points off the grid must be flagged
        for pt in pts[inside]:
            assert any(np.all((g.box(k)[:, 0] <= pt) & (pt <= g.box(k)[:, 1])) for k in cells)


def test_cells_of_points_owns_each_point_once():
    from reach.systems import taxinet

    grid = taxinet((4, 4)).grid
    pts = np.array([[-10.0, -30.0], [10.0, 30.0], [0.0, 0.0], [-4.9, 1.0], [11.0, 0.0]])
    cells, outside = grid.cells_of_points(pts)
    assert outside                                  # the last point is off the runway
    assert cells == sorted({0, 15, grid.flat_of((2, 2)), grid.flat_of((1, 2))})
    assert grid.cells_of_points(pts[:4]) == (cells, False)
