"""`reach run --cells reachable`: compute only the cells a time-window property can reach.

The property's forward graph needs S_0 = the cells meeting its initial box and S_{k+1} = the
successors of S_k, for the graph steps whose time intervals meet [0, t_end] (k < ceil(t_end / Δ),
Δ the graph step: ``ClosedLoopSystem.step_s``, or the control period at F Hz). So the run goes
frontier by frontier: compute the cells of S_k not stored yet (``run_once``: the ∞ Hz pipeline or
the fixed-frequency one, both resumable), read their successors from the store, go on. Cells
outside every S_k are never computed; the property check then finds every cell it needs
(a cell without successors, e.g. unresolved, ends its branch there and blocks the proof).

The successors followed are the stored ones and, once ``reach verify`` has run, the verified
ones too (a grown U can reach further). So after a verify pass the same ``reach run --cells
reachable`` computes the cells the verified graph added, and ``reach verify`` again checks just
those; repeat until the run computes nothing (the property check names any cell still missing).

Front end (touches the store, STYLE §1).
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from reach.base.cells import cell_numbers, models_by_cell
from checker.errors import InputError
from reach.store.run_store import RunStore
from reach.systems.closed_loop import ClosedLoopSystem

__all__ = ["REACHABLE", "run_reachable"]

REACHABLE = "reachable"


def _successors(run_dir: str, cells: list[int],
                follow_verified: bool = True) -> dict[int, list[int]]:
    """Stored successors of ``cells`` (current options hash), the verified ones included
    unless ``follow_verified`` is False."""
    with RunStore.open(run_dir) as store:
        digest = store.meta().get("options_hash")
        want = set(cells)
        return {k: sorted(set(cell_numbers(m["successors"] + (
            (m.get("verified_successors") or []) if follow_verified else []))))
                for k, m in models_by_cell(store.cells(digest)).items() if k in want}


def run_reachable(system: ClosedLoopSystem, run_dir: str, step_s: float,
                  run_once: Callable[[list[int]], object],
                  follow_verified: bool = True) -> tuple[int, int, float]:
    """Compute the property's reachable cells frontier by frontier; (computed, reached, s).

    ``follow_verified`` False: the analysis' own successors only (the cells one round of
    ``reach certify`` needs, so that a rerun of it computes nothing new)."""
    prop = system.time_property
    if prop is None:
        raise InputError(f"--cells {REACHABLE} needs a system with a time-window property; "
                         f"{system.name} has none", where="--cells", fix="e.g. --cells all")
    t0 = time.perf_counter()
    frontier, _ = system.grid.cells_touching(np.asarray(prop.initial_box, dtype=float))
    seen: set[int] = set()
    computed = 0
    for _ in range(max(1, math.ceil(prop.t_end_s / step_s - 1e-9))):
        todo = sorted(set(frontier) - seen)
        if todo:
            rep = run_once(todo)
            computed += int(getattr(rep, "computed", 0))
        seen |= set(frontier)
        succ = _successors(run_dir, sorted(frontier), follow_verified)
        frontier = sorted({s for k in frontier for s in succ.get(k, [])})
    return computed, len(seen), time.perf_counter() - t0
