"""reach: continuous-time (∞ Hz) verification of neural-network control loops.

Subpackages and modules (imported on demand; importing ``reach`` itself pulls in nothing heavy,
so ``reach.store`` stays stdlib-only for its readers):

    sets/        intervals, zonotopes (pure numpy)
    systems/     grid, closed-loop description, TaxiNet, the per-cell linear controller model
    algorithms/  simulate, linearize, reachability, cell_step, graph (P1/P2)
    options      frozen option dataclasses with the paper's defaults
    store        the run store (SQLite, one row per cell)
    pipeline     a whole run: workers, resume, summary
    cli          the `reach` command
"""
from __future__ import annotations

__all__ = ["algorithms", "cli", "errors", "options", "pipeline", "sets", "store", "systems"]
