"""Cell graph: P1 backward closure and P2 forward iteration on small hand-made graphs."""
from __future__ import annotations

from reach.graph.cell_graph import CellGraph, forward_reach, initial_cells, safe_region
from reach.base.options import GraphOptions
from reach.systems.grid import Grid


def _m(k, succ, status="ok", leaves=False):
    return {"id": f"cell_{k}", "successors": [f"cell_{s}" for s in succ], "status": status,
            "leaves_grid": leaves}


GRID = Grid((0.0, 0.0), (4.0, 1.0), (4, 1))        # 4 cells in a row


def test_p1_backward_from_unsafe():
    # 0 -> 1 -> 2 (leaves the grid); 3 -> 3 (self loop, safe)
    g = CellGraph.from_models(GRID, [_m(0, [1]), _m(1, [2]), _m(2, [], leaves=True), _m(3, [3])])
    p1 = safe_region(g)
    assert p1.safe == 1 and list(p1.safe_mask) == [False, False, False, True]
    assert p1.percent == 25.0


def test_missing_and_unresolved_cells_are_unsafe():
    g = CellGraph.from_models(GRID, [_m(0, [0]), _m(1, [0], status="unresolved"), _m(2, [0])])
    assert list(safe_region(g).safe_mask) == [True, False, True, False]   # cell 3 missing


def test_p2_converges_at_fixpoint():
    g = CellGraph.from_models(GRID, [_m(0, [1]), _m(1, [2]), _m(2, [2]), _m(3, [2])])
    r = forward_reach(g, [0, 3], GraphOptions(p2_steps=10))
    assert r.cells_per_step == [2, 2, 1] and r.converged and r.converged_step == 2
    assert not r.reaches_unsafe and r.final_cells == [2]


def test_p2_not_converged_and_unsafe():
    g = CellGraph.from_models(GRID, [_m(0, [1]), _m(1, [0]), _m(2, [3]), _m(3, [], leaves=True)])
    r = forward_reach(g, [0], GraphOptions(p2_steps=5))
    assert not r.converged and r.cells_per_step == [1] * 6 and not r.reaches_unsafe
    r = forward_reach(g, [2], GraphOptions(p2_steps=5))
    assert r.reaches_unsafe and r.first_unsafe_step == 1


def test_initial_cells_of_the_paper_box():
    grid = Grid((-10.0, -30.0), (10.0, 30.0), (128, 128))
    cells = initial_cells(grid, GraphOptions())
    ii = {grid.index_of(k)[0] for k in cells}
    jj = {grid.index_of(k)[1] for k in cells}
    assert min(ii) == 6 and max(ii) == 121 and min(jj) == 42 and max(jj) == 85
