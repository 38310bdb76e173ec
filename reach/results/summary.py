"""What a run's store says: cells done, P1 and P2 on the sampled graph and on the verified one.

Read-only (it opens the store, never writes); ``reach summary``, ``reach table`` and the
report read runs through here. The verified graph (:func:`verified_graph`) uses only verified
successors; a cell is unsafe in it unless its status is ``verified`` and it does not leave the
grid. Cells without verified fields of the current hash count as unsafe, so a partial pass
gives a sound (smaller) P1. A system with a time-window property gets its ``property`` entry
(:func:`reach.results.property.property_summary`: proven, violated or unknown).
"""
from __future__ import annotations

from typing import Any

from reach.graph.cell_graph import CellGraph, forward_reach, initial_cells, safe_region
from reach.graph.stored_graphs import verified_graph
from reach.base.verdicts import VerifiedStatus
from checker.errors import InputError
from reach.base.options import GraphOptions
from reach.systems.registry import build_system
from reach.store.run_store import RunStore
from reach.systems.closed_loop import ClosedLoopSystem

__all__ = ["PAPER_P1_PERCENT", "run_summary", "verified_summary", "format_verified"]

PAPER_P1_PERCENT = 84.0   # the paper's ∞ Hz P1 safe share (its table; TaxiNet's system field)


def _graph_options(system: ClosedLoopSystem, given: GraphOptions | None) -> GraphOptions:
    """The options given, else P2 from the system's own start box (a system without one and
    with other states than the default box's: the whole grid)."""
    if given is not None:
        return given
    if system.initial_box is not None:
        return GraphOptions(p2_initial_box=system.initial_box)
    if len(GraphOptions().p2_initial_box) != system.n_states:
        return GraphOptions(p2_initial_box=tuple((s.low, s.high) for s in system.states))
    return GraphOptions()


def run_summary(run_dir: str, graph_options: GraphOptions | None = None) -> dict[str, Any]:
    """Cells done, P1 and P2 of a run, read from its store (cells of the current hash only)."""
    with RunStore.open(run_dir, read_only=True) as store:
        meta = store.meta()
        if "options_hash" not in meta:
            raise InputError("the run has no metadata yet", file=store.path,
                             fix="run `reach run --out RUN` first")
        system = build_system(meta["system"], tuple(meta["grid"]))
        digest = meta["options_hash"]
        models = list(store.cells(digest))
        stats = list(store.all_stats(digest))
        stale = store.n_cells() - len(models)
    grid = system.grid
    graph_options = _graph_options(system, graph_options)
    verified = verified_summary(run_dir, graph_options)
    certified = None
    sampled_data: list = []
    if verified is not None:
        from reach.results.certified import certified_summary
        proven = [m for m in models if m.get("verified_status") is not None]
        certified = certified_summary(models, verified_graph(grid.n_cells, proven),
                                      graph_options, initial_cells(grid, graph_options),
                                      (meta.get("certify") or {}).get("proofs"))
        from reach.results.sampled_data import sampled_data_rows
        sampled_data = sampled_data_rows(meta, models, verified_graph(grid.n_cells, proven),
                                         graph_options, initial_cells(grid, graph_options))
    graph = CellGraph.from_models(grid, models)
    p1 = safe_region(graph)
    p2 = forward_reach(graph, initial_cells(grid, graph_options), graph_options)
    return {
        "run": run_dir, "system": meta["system"], "grid": meta["grid"],
        "network": meta["network"], "network_sha256": meta["network_sha256"],
        "options_hash": digest, "cells_total": grid.n_cells, "cells_done": len(models),
        "cells_stale": stale,
        "unresolved": sum(m["status"] != "ok" for m in models),
        "leaves_grid": sum(bool(m["leaves_grid"]) for m in models),
        "evaluations": sum(int(s.get("evaluations", 0)) for s in stats),
        "cell_seconds": sum(float(s.get("seconds", 0.0)) for s in stats),
        "p1": {"safe_cells": p1.safe, "safe_percent": p1.percent,
               "paper_safe_percent": system.paper_p1_percent,
               "complete": len(models) == grid.n_cells},
        "p2": {"initial_box": [list(b) for b in graph_options.p2_initial_box],
               "steps": graph_options.p2_steps, "cells_per_step": p2.cells_per_step,
               "converged": p2.converged, "converged_step": p2.converged_step,
               "reaches_unsafe": p2.reaches_unsafe, "first_unsafe_step": p2.first_unsafe_step},
        "verified": verified,
        "certified": certified,
        **({"sampled_data": sampled_data} if sampled_data else {}),
        **({"method": meta["method"]} if meta.get("method") == "set-chain" else {}),
        **_with_infinite_row(_property(run_dir, system), sampled_data),
    }


def _with_infinite_row(prop: dict[str, Any], sampled_data: list) -> dict[str, Any]:
    """The run's property; its answer also on the sampled-data row H = 0 (the ∞ Hz one)."""
    if sampled_data and prop.get("property"):
        from reach.results.sampled_data import property_brief
        sampled_data[0]["property"] = property_brief(prop["property"])
    return prop


def _property(run_dir: str, system: ClosedLoopSystem) -> dict[str, Any]:
    """{"property": ...} for a system with a time-window property, else nothing."""
    if system.time_property is None:
        return {}
    from reach.results.property import property_summary   # onnxruntime only when needed
    return {"property": property_summary(run_dir)}


def verified_summary(run_dir: str, graph_options: GraphOptions | None = None) -> dict | None:
    """P1/P2 on the verified graph, or None when no cell of the run has verified fields."""
    with RunStore.open(run_dir, read_only=True) as store:
        meta = store.meta()
        models = [m for m in store.cells(meta.get("options_hash"))
                  if m.get("verified_status") is not None]
    if not models or "system" not in meta:
        return None
    system = build_system(meta["system"], tuple(meta["grid"]))
    grid = system.grid
    graph_options = _graph_options(system, graph_options)
    graph = verified_graph(grid.n_cells, models)
    p1 = safe_region(graph)
    p2 = forward_reach(graph, initial_cells(grid, graph_options), graph_options)
    by = {s.value: sum(m["verified_status"] == s.value for m in models) for s in VerifiedStatus}
    broken = sum(bool(m.get("verified_broken")) for m in models)
    grew = sum(bool(m.get("verified_grew")) for m in models)
    return {"cells_with_verified_fields": len(models), "status_counts": by,
            "sampled_U_broken": broken, "U_grew": grew,
            "p1": {"safe_cells": p1.safe, "safe_percent": p1.percent,
                   "paper_safe_percent": system.paper_p1_verified_percent,
                   "complete": len(models) == grid.n_cells},
            "p2": {"converged": p2.converged, "converged_step": p2.converged_step,
                   "reaches_unsafe": p2.reaches_unsafe,
                   "first_unsafe_step": p2.first_unsafe_step,
                   "cells_per_step": p2.cells_per_step}}


def format_verified(v: dict) -> list[str]:
    """Human lines of :func:`verified_summary` for ``reach summary``."""
    p1, p2, c = v["p1"], v["p2"], v["status_counts"]
    note = "" if p1["complete"] else "  (cells without verified fields count as unsafe)"
    return [f"verified U: {v['cells_with_verified_fields']} cells with verified fields "
            f"({c['verified']} verified, {c['verified_unresolved']} verified but leave gamma, "
            f"{c['undecided']} undecided, {c['not_checked']} already unsafe; "
            f"{v['sampled_U_broken']} sampled U broken by a counterexample, {v['U_grew']} U grew)",
            f"P1 (verified U): {p1['safe_cells']} safe cells = {p1['safe_percent']:.2f} %"
            + ("" if p1["paper_safe_percent"] is None else
               f" (paper: {p1['paper_safe_percent']:.0f} %)") + note,
            "P2 (verified U): " + (f"converged at step {p2['converged_step']}" if p2["converged"]
                                   else "not converged") +
            (f"; reaches an unsafe cell at step {p2['first_unsafe_step']}"
             if p2["reaches_unsafe"] else "; never reaches an unsafe cell")]
