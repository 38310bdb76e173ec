"""The cell graph and the paper's two properties (paper Sec. "abstraction graph").

Nodes are cells; an edge k -> m says that from cell k the closed loop can be in cell m after one
step. A cell is *unsafe* when one of its sets leaves the grid, when it is ``unresolved`` (its sets
never fitted γ, so nothing is known), or when it was not computed.

* **P1** (safe region): backward closure from the unsafe cells over reversed edges; every cell
  that cannot reach an unsafe cell is safe forever (it has successors and all of them are safe,
  so by induction every step stays in safe cells). Reported as safe cells and % of all cells.
* **P2** (forward reach from an initial set): S_0 = cells meeting the initial box, S_{t+1} =
  successors of S_t, for ``p2_steps`` steps or until S_{t+1} = S_t (a fixpoint: then S_t for
  ever). We report |S_t| per step, whether and when it converged, and whether an unsafe cell was
  reached (then P2's sets are not sound beyond that cell, and the property fails).

Sound because edges over-approximate (successors are all cells the sound final set touches)
and unknown cells count as unsafe.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from reach.base.cells import cell_number
from reach.base.options import GraphOptions
from reach.systems.grid import Grid

__all__ = ["CellGraph", "P1Result", "P2Result", "safe_region", "initial_cells", "forward_reach"]


@dataclass(frozen=True)
class CellGraph:
    """Successor lists and unsafe flags per cell (absent cells are unknown, hence unsafe)."""

    n_cells: int
    successors: dict[int, list[int]]
    unsafe: frozenset[int]

    @classmethod
    def from_models(cls, grid: Grid, models: list[dict]) -> "CellGraph":
        """Build from cell-model dicts (the store's rows)."""
        succ: dict[int, list[int]] = {}
        unsafe = set(range(grid.n_cells))
        for m in models:
            k = cell_number(m["id"])
            succ[k] = [cell_number(s) for s in m["successors"]]
            if m["status"] == "ok" and not m["leaves_grid"]:
                unsafe.discard(k)
        return cls(grid.n_cells, succ, frozenset(unsafe))


@dataclass(frozen=True)
class P1Result:
    """P1: cells that provably never leave the grid."""

    safe: int
    total: int
    safe_mask: np.ndarray

    @property
    def percent(self) -> float:
        """Safe cells as % of all cells of the grid."""
        return 100.0 * self.safe / self.total


@dataclass(frozen=True)
class P2Result:
    """P2: forward reach from the initial cells."""

    cells_per_step: list[int]
    converged: bool
    converged_step: int | None
    reaches_unsafe: bool
    first_unsafe_step: int | None
    final_cells: list[int]


def safe_region(graph: CellGraph) -> P1Result:
    """Backward closure from the unsafe cells; the rest is safe."""
    preds: list[list[int]] = [[] for _ in range(graph.n_cells)]
    for k, succ in graph.successors.items():
        for m in succ:
            preds[m].append(k)
    bad = np.zeros(graph.n_cells, dtype=bool)
    queue = deque(graph.unsafe)
    for k in graph.unsafe:
        bad[k] = True
    while queue:
        m = queue.popleft()
        for k in preds[m]:
            if not bad[k]:
                bad[k] = True
                queue.append(k)
    return P1Result(safe=int((~bad).sum()), total=graph.n_cells, safe_mask=~bad)


def initial_cells(grid: Grid, options: GraphOptions) -> list[int]:
    """Cells meeting the P2 initial box."""
    cells, _ = grid.cells_touching(np.asarray(options.p2_initial_box, dtype=float))
    return cells


def forward_reach(graph: CellGraph, start: list[int], options: GraphOptions) -> P2Result:
    """Iterate S_{t+1} = successors(S_t) up to ``p2_steps`` steps or a fixpoint."""
    current = frozenset(start)
    counts = [len(current)]
    first_unsafe = 0 if current & graph.unsafe else None
    converged_step = None
    for step in range(1, options.p2_steps + 1):
        nxt = frozenset(m for k in current for m in graph.successors.get(k, []))
        if first_unsafe is None and nxt & graph.unsafe:
            first_unsafe = step
        if nxt == current:
            converged_step = step - 1
            break
        current = nxt
        counts.append(len(current))
    return P2Result(cells_per_step=counts, converged=converged_step is not None,
                    converged_step=converged_step, reaches_unsafe=first_unsafe is not None,
                    first_unsafe_step=first_unsafe, final_cells=sorted(current))
