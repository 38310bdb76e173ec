"""A run folder read for the report: its metadata, current cells, cell graph and P2 horizon
(:class:`~reach.report.table.LoadedRun`), and its "∞ with verified U" view.

The run's system is built here, from the registry by the name in its metadata; the table
and the figures take the loaded run, so they need no registry.
"""
from __future__ import annotations

import math

from checker.errors import InputError
from reach.base.options import FixedFrequencyOptions, GraphOptions, graph_options_for
from reach.graph.cell_graph import CellGraph
from reach.report.table import LoadedRun, has_verified
from reach.store.run_store import RunStore
from reach.systems.registry import build_system

__all__ = ["load_run", "load_views"]


def load_run(path: str, verified: bool = False) -> LoadedRun:
    """Read a run folder: metadata, current cells, the cell graph and P2's horizon.

    ``verified``: the "∞ with verified U" view of an ∞ Hz run (graph on verified successors).
    """
    with RunStore.open(path, read_only=True) as store:
        meta = store.meta()
        if "options_hash" not in meta:
            raise InputError("the run has no metadata yet", file=store.path,
                             fix="run `reach run --out RUN` first")
        digest = meta["options_hash"]
        models = list(store.cells(digest))
        stats = list(store.all_stats(digest))
    system = build_system(meta.get("system", "taxinet"), tuple(meta.get("grid", (128, 128))))
    hz = float(meta["hz"]) if meta.get("hz") not in (None, "inf") else math.inf
    base = GraphOptions(**({} if system.initial_box is None else
                           {"p2_initial_box": system.initial_box}))
    gopt = graph_options_for(FixedFrequencyOptions(hz=hz), base) if math.isfinite(hz) else base
    if verified:
        from reach.graph.stored_graphs import verified_graph

        graph = verified_graph(system.grid.n_cells, models)
        models = [m for m in models if m.get("verified_status") is not None]
    else:
        graph = CellGraph.from_models(system.grid, models)
    return LoadedRun(path, meta, system, models, stats, hz, verified, graph, gopt)


def load_views(path: str) -> list[LoadedRun]:
    """The run, and its verified-U view when ``reach verify`` ran on it."""
    run = load_run(path)
    return [run] + ([load_run(path, verified=True)] if has_verified(run.models) else [])
