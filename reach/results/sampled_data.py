"""Certified P1/P2 as functions of the sampling period: one row per stored (H, D) question.

Read-only. Row H = D = 0 is the ∞ Hz certified graph itself (the run's ``verified_*`` fields);
each stored question (:mod:`reach.passes.sampled_data`) gets the graph of its certified cells:
their ``sampled_data`` successors, every other cell unsafe. Why its P1 is sound for every
sampling with gaps ≤ H and delays ≤ D: :mod:`reach.engine.proofs.sampled_data`. A record whose
hash is not the one the question was last computed with (a proof changed since) counts as not
certified, so a stale record only makes P1 smaller.
"""
from __future__ import annotations

from collections import Counter

from reach.base.cells import cell_number, cell_numbers
from reach.graph.cell_graph import CellGraph, forward_reach, safe_region

__all__ = ["SAMPLED_FIELD", "sampled_data_rows", "format_sampled_data"]

SAMPLED_FIELD = "sampled_data"


def _row(h: float, d: float, graph: CellGraph, graph_options, initial: list[int],
         counts: dict) -> dict:
    p1 = safe_region(graph)
    p2 = forward_reach(graph, initial, graph_options)
    return {"max_period_s": h, "delay_s": d, "certified_cells": n_cells_safe(graph),
            "not_certified": counts,
            "p1": {"safe_cells": p1.safe, "safe_percent": p1.percent},
            "p2": {"converged": p2.converged, "converged_step": p2.converged_step,
                   "reaches_unsafe": p2.reaches_unsafe, "first_unsafe_step": p2.first_unsafe_step,
                   "cells_per_step": p2.cells_per_step}}


def n_cells_safe(graph: CellGraph) -> int:
    """Cells not marked unsafe."""
    return graph.n_cells - len(graph.unsafe)


def sampled_data_rows(meta: dict, models: list[dict], certified_graph: CellGraph,
                      graph_options, initial: list[int]) -> list[dict]:
    """Rows sorted by H + D, the ∞ Hz one first; [] when no question is stored."""
    questions = meta.get(SAMPLED_FIELD) or {}
    if not questions:
        return []
    rows = [_row(0.0, 0.0, certified_graph, graph_options, initial, {})]
    n = certified_graph.n_cells
    for tag, q in sorted(questions.items(),
                         key=lambda kv: (kv[1]["max_period_s"] + kv[1]["delay_s"], kv[0])):
        succ: dict[int, list[int]] = {}
        unsafe = set(range(n))
        counts: Counter = Counter()
        for m in models:
            rec = (m.get(SAMPLED_FIELD) or {}).get(tag)
            if not rec or rec.get("hash") != q["hash"]:
                continue
            k = cell_number(m["id"])
            counts[rec["status"]] += 1
            if rec["status"] == "certified" and not rec["leaves_grid"]:
                succ[k] = cell_numbers(rec["successors"])
                unsafe.discard(k)
            elif rec["status"] == "certified":
                counts["leaves_grid"] += 1
        counts.pop("certified", None)
        rows.append(_row(q["max_period_s"], q["delay_s"], CellGraph(n, succ, frozenset(unsafe)),
                         graph_options, initial, dict(sorted(counts.items()))))
    return rows


def format_sampled_data(rows: list[dict]) -> list[str]:
    """``reach summary``'s lines: one per question."""
    out = ["sampled data (certified for every sampling gap <= H, delay <= D):"]
    for r in rows:
        p2 = r["p2"]
        conv = (f"P2 converged at step {p2['converged_step']}" if p2["converged"]
                else "P2 not converged")
        label = "∞ Hz (H = 0)" if r["max_period_s"] + r["delay_s"] == 0 else \
            f"H <= {r['max_period_s']:g} s, D <= {r['delay_s']:g} s"
        why = ", ".join(f"{n} {k}" for k, n in r["not_certified"].items() if n)
        out.append(f"  {label}: P1 {r['p1']['safe_percent']:.2f} %, {conv}, "
                   f"{r['certified_cells']} cells certified" + (f" (lost: {why})" if why else ""))
    return out
