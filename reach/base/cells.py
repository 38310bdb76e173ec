"""Cell records and the one cell-id codec: ``cell_<k>`` <-> flat index ``k``.

Every stored cell model carries ``"id": "cell_<k>"`` and names its successors the same way; the
store keys rows by ``k``. :func:`cell_name` and :func:`cell_number` are the only places that
spell or parse that form; they are :mod:`checker.cell_ids`'s (the lowest layer, so the checker's
front end, vnngen and reach share one codec), re-exported here (grid-aware parsing of user
input, ``cell_<i>_<j>`` and ranges, stays in :mod:`reach.systems.grid`). :class:`CellRecord`
is what a unit of work returns for one cell and what the run layer hands to the store: the
cell, the model fields to store, and bookkeeping.

Stdlib only, so the store, the algorithms, the exports and ``vnngen`` can all use it.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from checker.cell_ids import cell_name, cell_number, cell_numbers

__all__ = ["CellRecord", "cell_name", "cell_number", "cell_numbers", "models_by_cell"]


def models_by_cell(models: Iterable[dict]) -> dict[int, dict]:
    """Stored models keyed by their flat index."""
    return {cell_number(m["id"]): m for m in models}


@dataclass(frozen=True)
class CellRecord:
    """One finished cell: ``model`` = the model (a new row) or the fields to add to it (a
    later pass), ``stats`` = bookkeeping stored beside it (seconds, evaluations, ...)."""

    k: int
    model: dict[str, Any]
    stats: dict[str, Any] = field(default_factory=dict)
