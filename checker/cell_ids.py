"""The one cell-id codec of the project: ``cell_<k>`` <-> flat grid index ``k``.

A reach run stores each cell model with ``"id": "cell_<k>"`` and names its successors the same
way; vnngen names a cell's property ``vnnlib/cell_<k>.vnnlib``; ``checker verify cell_<k>``
finds it again. :func:`cell_name` and :func:`cell_number` are the only places that spell or
parse that form. They live here, in the lowest layer (checker imports nothing from reach or
vnngen), so ``reach.base.cells``, vnngen and the checker's front end share one codec instead of three
that could drift. Grid-aware parsing of user input (``cell_<i>_<j>``, ranges) stays with the
grid (``reach.systems.grid``). Stdlib only.
"""
from __future__ import annotations

from collections.abc import Iterable

__all__ = ["CELL_PREFIX", "cell_name", "cell_number", "cell_numbers"]

CELL_PREFIX = "cell_"


def cell_name(k: int) -> str:
    """Flat index -> stored id: 7 -> 'cell_7'."""
    return f"{CELL_PREFIX}{int(k)}"


def cell_number(name: str) -> int:
    """Stored id -> flat index: 'cell_7' -> 7 (ValueError for anything else)."""
    ok = isinstance(name, str) and name.startswith(CELL_PREFIX)
    digits = name[len(CELL_PREFIX):] if ok else ""
    if not (digits.isascii() and digits.isdigit()):
        raise ValueError(f"not a stored cell id: {name!r} (expected 'cell_<k>')")
    return int(digits)


def cell_numbers(names: Iterable[str]) -> list[int]:
    """Stored ids -> flat indices, in order (e.g. a model's ``successors``)."""
    return [cell_number(s) for s in names]
