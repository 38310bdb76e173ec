"""Cell records and the one cell-id codec: ``cell_<k>`` <-> flat index ``k``.

Every stored cell model carries ``"id": "cell_<k>"`` and names its successors the same way; the
store keys rows by ``k``. :func:`cell_name` and :func:`cell_number` are the only places that
spell or parse that form (grid-aware parsing of user input, ``cell_<i>_<j>`` and ranges, stays in
:mod:`reach.systems.grid`). :class:`CellRecord` is what a unit of work returns for one cell and
what the run layer hands to the store: the cell, the model fields to store, and bookkeeping.

Stdlib only, so the store, the algorithms, the exports and ``vnngen`` can all use it.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["CellRecord", "cell_name", "cell_number", "cell_numbers", "models_by_cell"]

_PREFIX = "cell_"


def cell_name(k: int) -> str:
    """Flat index -> stored id: 7 -> 'cell_7'."""
    return f"{_PREFIX}{int(k)}"


def cell_number(name: str) -> int:
    """Stored id -> flat index: 'cell_7' -> 7 (ValueError for anything else)."""
    if not isinstance(name, str) or not name.startswith(_PREFIX) or \
            not name[len(_PREFIX):].isdigit():
        raise ValueError(f"not a stored cell id: {name!r} (expected 'cell_<k>')")
    return int(name[len(_PREFIX):])


def cell_numbers(names: Iterable[str]) -> list[int]:
    """Stored ids -> flat indices, in order (e.g. a model's ``successors``)."""
    return [cell_number(s) for s in names]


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
