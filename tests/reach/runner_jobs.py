"""Toy jobs for the run-layer tests (module level: workers import them by name)."""
from __future__ import annotations

import os
import time
from collections.abc import Sequence

from reach.base.cells import CellRecord


def setup_slow(spec: dict, threads: int) -> dict:
    """Context: the spec as given (seconds per chunk in it)."""
    return dict(spec)


def work_slow(context: dict, cells: Sequence[int]) -> list[CellRecord]:
    """k -> k*k after a pause, with the worker's pid (to find and kill it)."""
    time.sleep(context["seconds"])
    return [CellRecord(k, {"square": k * k}, {"pid": os.getpid()}) for k in cells]


def work_meeting(context: dict, cells: Sequence[int]) -> list[CellRecord]:
    """:func:`work_slow` after this worker has signed in under ``context["folder"]`` and seen
    ``context["workers"]`` workers there (at most 60 s): every worker of the pool takes a chunk,
    however late the machine lets one start."""
    folder = context["folder"]
    open(os.path.join(folder, str(os.getpid())), "w").close()
    deadline = time.monotonic() + 60.0
    while len(os.listdir(folder)) < context["workers"] and time.monotonic() < deadline:
        time.sleep(0.01)
    return work_slow(context, cells)


def work_failing(context: dict, cells: Sequence[int]) -> list[CellRecord]:
    """Raises on cell 13, as a bug in a worker would."""
    if 13 in cells:
        raise ZeroDivisionError("planted failure in cell 13")
    return work_slow(context, cells)
