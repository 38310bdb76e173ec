"""Certified P1/P2 as functions of the sampling period: one row per stored (H, D) question.

Read-only. Row H = D = 0 is the ∞ Hz certified graph itself (the run's ``verified_*`` fields);
each stored question (:mod:`reach.passes.sampled_data`) gets the graph of its certified cells:
their ``sampled_data`` successors, every other cell unsafe. Why its P1 is sound for every
sampling with gaps ≤ H and delays ≤ D: :mod:`reach.engine.proofs.sampled_data`. A record whose
hash is not the one the question was last computed with (a proof changed since) counts as not
certified, so a stale record only makes P1 smaller.

A system with a time-window property (the pendulum's) gets the property's answer per row:
``violated`` when a sampling with gaps ≤ H breaks it in simulation with the ONNX network in the
loop (``falsify_sampled``: periodic sampling at H, H/2, H/5, ... each a sampling with gaps ≤ H,
replayed at a quarter step), ``proven`` when the window check over the graph of the cells
certified at H, with their stored sets under U_λ, holds, ``unknown`` otherwise. A proof beside
a counterexample, or a counterexample's run outside complete sound sets, is a soundness bug
and raises :class:`SoundnessViolation`. Row H = 0 carries the run's own ∞ Hz answer
(``property_brief`` of ``reach summary``'s ``property``).
"""
from __future__ import annotations

from collections import Counter

from checker.errors import InputError, SoundnessViolation
from reach.base.cells import cell_number, cell_numbers
from reach.graph.cell_graph import CellGraph, forward_reach, safe_region
from reach.graph.time_property import CellSets, check_time_property, envelope_excess
from reach.systems.time_property import TimeWindowProperty

__all__ = ["SAMPLED_FIELD", "sampled_data_rows", "format_sampled_data", "falsify_sampled",
           "property_brief", "FALSIFY_DIVISORS"]

# the periods a sampled falsification tries: H / n, coarse to fine (1 ms at the finest)
FALSIFY_DIVISORS = (1, 2, 5, 10, 20, 50)
FINEST_PERIOD_S = 1e-3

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


def falsify_sampled(system, network_path: str, max_period_s: float) -> dict | None:
    """The time-window property simulated with the ONNX network sampled periodically at
    H / n (``FALSIFY_DIVISORS``, down to ``FINEST_PERIOD_S``), each output held: every one is
    a sampling with gaps ≤ H. The first period with a replayed counterexample, else the finest
    tried, as ``falsify_for_run``'s JSON with ``periods_tried``; None without a property."""
    from reach.results.property import falsify_for_run      # onnxruntime only when needed

    if system.time_property is None:
        return None
    tried: list[float] = []
    last = None
    for n in FALSIFY_DIVISORS:
        p = max_period_s / n
        if p < FINEST_PERIOD_S * (1 - 1e-9):
            break
        try:
            f = falsify_for_run(system, network_path, p)
        except InputError as exc:          # this period does not divide the horizon
            if "does not divide" not in str(exc):
                raise
            continue
        tried.append(p)
        last = f
        if f["counterexample"]:
            break
    if last is None:
        return None
    return {**last, "max_period_s": max_period_s, "periods_tried": tried}


def property_brief(prop: dict) -> dict:
    """The answer of a ``property`` entry without its envelope and trajectory (row H = 0)."""
    cex = prop.get("counterexample")
    return {"answer": prop["answer"], "reason": prop["reason"],
            "controller": prop.get("controller"),
            "counterexample": None if not cex else
            {k: v for k, v in cex.items() if k != "trajectory"},
            "margin": (prop.get("proof") or {}).get("margin")}


def _cell_sets(models: list[dict], tag: str, digest: str) -> dict[int, CellSets]:
    """The window check's view of every stored cell at one question."""
    out = {}
    for m in models:
        k = cell_number(m["id"])
        rec = (m.get(SAMPLED_FIELD) or {}).get(tag)
        if not rec or rec.get("hash") != digest:
            out[k] = CellSets(False, [], None, "not certified at ∞ Hz")
        elif rec["status"] != "certified":
            out[k] = CellSets(False, [], None, rec["status"])
        elif rec["leaves_grid"]:
            out[k] = CellSets(False, cell_numbers(rec["successors"]), None,
                              "its sets leave the grid")
        elif rec.get("time_boxes") is None:
            out[k] = CellSets(False, cell_numbers(rec["successors"]), None,
                              "no time-interval sets stored")
        else:
            out[k] = CellSets(True, cell_numbers(rec["successors"]), rec["time_boxes"])
    return out


def _property_row(system, q: dict, tag: str, models: list[dict]) -> dict:
    """The property's answer at one question (module docstring)."""
    prop = system.time_property
    single = isinstance(prop, TimeWindowProperty)
    rate = getattr(system.plant, "state_rate_bound", None)
    rate_bound = None if rate is None or not single else \
        (lambda box: rate(prop.state_index, box))
    check = check_time_property(prop, system.grid, system.step_s,
                                _cell_sets(models, tag, q["hash"]),
                                f"U_λ at H = {q['max_period_s']:g} s, D = {q['delay_s']:g} s",
                                rate_bound)
    fals = q.get("property_falsification")
    cex = (fals or {}).get("counterexample")
    where = f"{tag} of the run"
    if cex and check.holds:
        raise SoundnessViolation(f"{where}: the property is proven from the sets with U_λ, yet "
                                 f"sampling every {fals['period_s']:g} s from {cex['start']} "
                                 "violates it in simulation")
    inside = None
    if cex and not check.blocked:
        excess = envelope_excess(check.envelope, cex["trajectory"], prop.state_index if single
                                 else [i for i, _, _ in prop.constraints])
        if excess > 1e-6:
            raise SoundnessViolation(f"{where}: the sampled counterexample's run leaves the "
                                     f"sound sets with U_λ by {excess:.3g}")
        inside = True
    answer = "violated" if cex else ("proven" if check.holds else "unknown")
    if cex:
        reason = (f"sampled every {fals['period_s']:g} s (gaps <= {q['max_period_s']:g} s) "
                  f"from {cex['start']}: {prop.name} broken at t = {cex['time_s']:g} s")
    else:
        reason = check.reason
        if fals is None:
            reason += "; not falsified (no period H/n divides the horizon)"
        elif answer == "unknown":
            reason += (f"; no counterexample sampling every "
                       f"{', '.join(f'{p:g}' for p in fals['periods_tried'])} s (smallest "
                       f"margin {fals['best_margin']:.4g} from {fals['best_start']})")
    return {"answer": answer, "reason": reason,
            "counterexample": None if not cex else {**cex, "period_s": fals["period_s"]},
            "counterexample_inside_sound_sets": inside,
            "periods_falsified": None if fals is None else fals["periods_tried"],
            "proof": check.to_dict()}


def sampled_data_rows(meta: dict, models: list[dict], certified_graph: CellGraph,
                      graph_options, initial: list[int]) -> list[dict]:
    """Rows sorted by H + D, the ∞ Hz one first; [] when no question is stored."""
    questions = meta.get(SAMPLED_FIELD) or {}
    if not questions:
        return []
    system = None
    if meta.get("system"):
        from reach.systems.registry import build_system
        system = build_system(meta["system"], tuple(meta["grid"]))
        if system.time_property is None:
            system = None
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
        if system is not None:
            rows[-1]["property"] = _property_row(system, q, tag, models)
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
        if r.get("property"):
            out.append(f"      property: {r['property']['answer'].upper()} "
                       f"({r['property']['reason']})")
    return out
