"""The cell graphs of a run's stored cell models: the sampled one and the verified one.

The sampled graph takes each model's sampled successors (a cell is unsafe unless its status is
``ok`` and its sets stay inside the grid); the verified graph takes only verified successors,
and a cell is unsafe in it unless its ``verified_status`` is ``verified`` and its proven sets
stay inside the grid. Why the verified graph's P1 is sound: its edges come from a proven U and
a sound reach step, and every cell without such a proof (no verified fields, another pass
hash) counts as unsafe, so a partial proof only makes P1 smaller.

Pure functions of the models (no store): the summary, the passes on the P1 gap's roots and the
report all build the graphs here.
"""
from __future__ import annotations

from reach.base.cells import cell_number, cell_numbers
from reach.base.verdicts import VerifiedStatus
from reach.graph.cell_graph import CellGraph

__all__ = ["sampled_and_certified_graphs", "verified_graph"]


def verified_graph(n_cells: int, models: list[dict], digest: str | None = None) -> CellGraph:
    """Graph on verified successors only; unsafe unless ``verified`` and inside the grid."""
    succ: dict[int, list[int]] = {}
    unsafe = set(range(n_cells))
    for m in models:
        if m.get("verified_status") is None or (digest and m.get("verified_hash") != digest):
            continue
        k = cell_number(m["id"])
        succ[k] = cell_numbers(m.get("verified_successors") or [])
        if m["verified_status"] == VerifiedStatus.VERIFIED.value and \
                not m.get("verified_leaves_grid", True):
            unsafe.discard(k)
    return CellGraph(n_cells, succ, frozenset(unsafe))


def sampled_and_certified_graphs(n_cells: int, models: dict[int, dict]
                                 ) -> tuple[CellGraph, CellGraph]:
    """(sampled graph, certified graph) of a run's stored models by cell: the sampled one on
    each model's sampled successors (unsafe unless ``ok`` and inside the grid), the certified
    one :func:`verified_graph` of the models with verified fields."""
    unsafe = set(range(n_cells)) - {k for k, m in models.items()
                                    if m["status"] == "ok" and not m["leaves_grid"]}
    sampled = CellGraph(n_cells, {k: cell_numbers(m["successors"]) for k, m in models.items()},
                        frozenset(unsafe))
    proven = [m for m in models.values() if m.get("verified_status") is not None]
    return sampled, verified_graph(n_cells, proven)
