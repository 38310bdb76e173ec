"""The successor cells of a reach step: the grid cells its final set meets.

Paper step 3: successors = the cells that the final set touches. The final set is a zonotope;
its box is a cheap over-approximation that also meets cells the set itself misses (a set
stretched along a diagonal of the state space touches about a third fewer cells than its box:
on 300 paper-network cells, 9399 against 13461). With ``successors_from_set`` (the default)
a cell the box meets is dropped when a separating direction proves it misses the zonotope
(:meth:`reach.sets.zonotope.Zonotope.meets_boxes`, exact in 2-D).

Why sound: every state the step reaches at the horizon lies in the final zonotope (the
engine's guarantee); a point of the zonotope inside the grid lies in some closed cell, that
cell meets the zonotope, so it is never dropped (``meets_boxes`` calls a cell missed only with
a separation margin far above the float64 rounding), and it is among the cells the box meets
(``Grid.cells_touching``). Leaving the grid is read from the box: for an axis-aligned grid the
zonotope's extent along each axis is its box (up to the box's outward rounding), so the box
leaves the grid exactly when the set does, or is called leaving when it nearly does.
"""
from __future__ import annotations

import numpy as np

from reach.sets.zonotope import Zonotope
from reach.systems.grid import Grid

__all__ = ["successor_cells"]


def successor_cells(grid: Grid, final_set: Zonotope | None, final_box: np.ndarray,
                    from_set: bool = True) -> tuple[list[int], bool]:
    """(cells the final set meets, whether the final set leaves the grid).

    ``from_set=False`` or no ``final_set``: the cells the box meets (``Grid.cells_touching``).
    """
    cells, leaves = grid.cells_touching(np.asarray(final_box, dtype=float))
    if not from_set or final_set is None or len(cells) <= 1:
        return cells, leaves
    meets = final_set.meets_boxes(grid.boxes(cells))
    return [k for k, m in zip(cells, meets) if m], leaves
