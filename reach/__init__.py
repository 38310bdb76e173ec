"""reach: continuous-time (∞ Hz) verification of neural-network control loops.

The folders are the data flow of one cell, bottom to top (each imports only the ones below;
``tests/test_architecture.py`` holds the import-linter contracts that keep it so). Importing
``reach`` itself pulls in nothing heavy, so ``reach.store`` stays stdlib-only for its readers.

    base/      cell ids and records, the option dataclasses (stdlib only)
    sets/      intervals, zonotopes, outward rounding (pure numpy)
    systems/   grid, closed-loop description, TaxiNet, the pendulum, the per-cell linear
               model; the registry and the controller loader
    graph/     the cell graph, P1/P2, time-window properties, falsification
    engine/    per cell: abstraction (simulate, fit, U), reach_step (sound reachability),
               bounds (sound control bounds), proofs (U proven, sharpened)
    store/     the run store (SQLite, one row per cell), its lock, rerun check, bounds loading
    runner/    the run layer: jobs over cells on local processes or Dask
    results/   what a run's store says: summary, certified status, property answers
    passes/    one kind of work over a run's cells each; they never import each other
    certify/   the certified analysis: the passes chained as stages
    report/    the paper's table, figures, HTML report
    cli/       the `reach` command: one parser, one error boundary
"""
from __future__ import annotations

__all__ = ["base", "certify", "cli", "engine", "graph", "passes", "report", "results", "runner",
           "sets", "store", "systems"]
