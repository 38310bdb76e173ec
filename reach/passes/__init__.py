"""Passes: each one kind of work over a run's cells, on the run layer, into the store.

    analysis      the ∞ Hz run (`reach run`)
    fixed         the fixed-frequency run (`reach run --hz F`)
    reachable     only the cells a time-window property reaches, frontier by frontier
    verify        U proven by the checker (`reach verify`)
    from_bounds   U proven from stored sound bounds (`reach verify --u-from-bounds`)
    sharpen       more proofs from the same bounds for the cells that cost P1
    tighten       the checker's re-bloat on the cells that cost P1
    refine        which cells' bounds to tighten next (a query)

``gap_roots`` is what the passes on the P1 gap's roots share.
"""
from __future__ import annotations

__all__ = ["analysis", "fixed", "from_bounds", "gap_roots", "reachable", "refine", "sharpen",
           "tighten", "verify"]
