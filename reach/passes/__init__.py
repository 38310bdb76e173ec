"""Passes: each one kind of work over a run's cells, on the run layer, into the store.

    analysis      the ∞ Hz run (`reach run`)
    fixed         the fixed-frequency run (`reach run --hz F`)
    reachable     only the cells a time-window property reaches, frontier by frontier
    verify        U proven by the checker (`reach verify`)
    from_bounds   U proven from stored sound bounds (`reach verify --u-from-bounds`)
    sharpen       more proofs from the same bounds for the cells that cost P1
    tighten       the checker's re-bloat on the cells that cost P1
    refine        which cells' bounds to tighten next (a query)
    sampled_data  the certified cells at a sampling period ≤ H (and delay ≤ D)

What they share is in modules they import, never in another pass: ``scaffold`` (run requests
and reports, the metadata check, the verified tally), ``checker_cells`` (the checker's
re-bloat of stored cells), ``gap_roots`` (the budget and the gap of the passes on its roots).
An import-linter contract (``pyproject.toml``) keeps the passes independent.
"""
from __future__ import annotations

__all__ = ["analysis", "checker_cells", "fixed", "from_bounds", "gap_roots", "reachable", "refine",
           "sampled_data", "scaffold", "sharpen", "tighten", "verify"]
