"""What a run has *proven*: each cell's certified status, its reason if not, its proof, P1/P2.

A cell is ``certified`` when its verified fields (``reach verify`` / ``reach certify``) say
``verified`` and its sound sets stay inside the grid: U is proven over γ × latents and the sound
reach step with that U stays in γ, so its ``verified_successors`` are sound edges. Every other
cell is unsafe, with the first reason that applies:

``unresolved``                 the analysis never fitted γ (its sampled sets kept leaving it)
``leaves_grid``                a sound set (sampled U, or proven U) leaves the grid
``left_gamma_with_proven_U``   U is proven, but the reach set with it leaves every γ tried
``undecided``                  no proof either way (no bounds, or the checker timed out)
``no_proof``                   no verified fields yet (the certify stages have not reached it)

The certified graph is the verified graph (``reach.results.summary.verified_graph``): it uses only
verified successors and counts every cell that is not certified as unsafe, so its P1 is sound.
A cell ``reach certify``'s tightening stage gave two usable proofs holds their combination: the
intersection of the two proofs' successors (``reach.graph.p1_gap.intersect_proofs``, method
e.g. ``cell-lines+checker``), so every reader of ``verified_successors`` uses it. Likewise a cell
the sharpen stage gave more proofs from the bounds holds the successors they all share
(:mod:`reach.passes.sharpen`, proof e.g. ``cell-lines+sharpened``).
"""
from __future__ import annotations

from collections import Counter

__all__ = ["REASONS", "cell_certificate", "certified_summary", "format_certified"]

REASONS = ("unresolved", "leaves_grid", "left_gamma_with_proven_U", "undecided", "no_proof")


def cell_certificate(model: dict, proofs: dict[str, str] | None = None) -> tuple[str, str | None]:
    """(``certified`` or the reason it is not, the proof that certifies it or None).

    ``proofs`` maps a pass hash to the name of the stage that wrote it (``reach certify`` keeps
    that map in the run's metadata), so the proof names the bounds run or the checker."""
    vs = model.get("verified_status")
    if vs is None:
        if model.get("status") != "ok":
            return "unresolved", None
        return ("leaves_grid", None) if model.get("leaves_grid") else ("no_proof", None)
    if vs == "not_checked":
        return ("unresolved", None) if model.get("status") != "ok" else ("leaves_grid", None)
    if vs == "undecided":
        return "undecided", None
    if vs == "verified_unresolved":
        # the cell-bounds pass records why (a set past the grid's edge, or out of every γ)
        why = model.get("verified_reason")
        return ("leaves_grid" if why == "leaves_grid" else "left_gamma_with_proven_U"), None
    if model.get("verified_leaves_grid"):
        return "leaves_grid", None
    stage = (proofs or {}).get(str(model.get("verified_hash")))
    method = str(model.get("verified_proof") or model.get("verified_method") or "checker")
    return "certified", f"{stage} ({method})" if stage and method != "checker" else \
        stage or method


def certified_summary(models: list[dict], graph, graph_options, initial: list[int],
                      proofs: dict[str, str] | None = None) -> dict:
    """Certified P1/P2 of a run's cell models and the per-reason counts of the other cells.

    ``graph`` is the run's verified graph (``reach.results.summary.verified_graph``)."""
    from reach.graph.cell_graph import forward_reach, safe_region

    n_cells = graph.n_cells
    certs = [cell_certificate(m, proofs) for m in models]
    status = Counter(c[0] for c in certs)
    status["no_proof"] += n_cells - len(models)        # cells the analysis has not computed
    by_proof = Counter(c[1] for c in certs if c[0] == "certified")
    # the cells ``reach certify``'s tightening stage gave the checker's re-bloat
    records = [m["tighten"] for m in models if isinstance(m.get("tighten"), dict)]
    # and the cells its sharpen stage gave more proofs from the bounds
    sharp = [m["sharpen"] for m in models if isinstance(m.get("sharpen"), dict)]
    p1 = safe_region(graph)
    p2 = forward_reach(graph, initial, graph_options)
    return {
        "certified_cells": status["certified"],
        "not_certified": {r: status[r] for r in REASONS},
        "proofs": dict(sorted(by_proof.items())),
        "tightened": {"tried": len(records),
                      "use_checker_proof": sum(r.get("used") == "checker" for r in records),
                      "use_both_proofs": sum(r.get("used") == "both" for r in records)},
        "sharpened": {"tried": len(sharp),
                      "fewer_successors": sum(r.get("after", 0) < r.get("before", 0)
                                              for r in sharp)},
        "p1": {"safe_cells": p1.safe, "safe_percent": p1.percent,
               "complete": status["no_proof"] == 0},
        "p2": {"converged": p2.converged, "converged_step": p2.converged_step,
               "reaches_unsafe": p2.reaches_unsafe, "first_unsafe_step": p2.first_unsafe_step,
               "cells_per_step": p2.cells_per_step},
    }


def format_certified(c: dict, sampled_p1_percent: float) -> list[str]:
    """The lines ``reach summary`` leads with."""
    p1, p2 = c["p1"], c["p2"]
    why = ", ".join(f"{n} {r}" for r, n in c["not_certified"].items() if n)
    proofs = ", ".join(f"{n} by {p}" for p, n in c["proofs"].items())
    conv = (f"converged at step {p2['converged_step']}" if p2["converged"]
            else f"not converged within {len(p2['cells_per_step']) - 1} steps")
    unsafe = (f"; reaches an unsafe cell at step {p2['first_unsafe_step']}"
              if p2["reaches_unsafe"] else "; never reaches an unsafe cell")
    note = "" if p1["complete"] else "  (cells without a proof count as unsafe)"
    t = c.get("tightened") or {}
    tightened = (f"; tightened: {t['tried']} cells given the checker's re-bloat, "
                 f"{t['use_checker_proof']} use its proof, {t.get('use_both_proofs', 0)} the "
                 f"intersection of both" if t.get("tried") else "")
    sh = c.get("sharpened") or {}
    sharpened = (f"; sharpened: {sh['tried']} cells given more proofs from the bounds, "
                 f"{sh['fewer_successors']} with fewer successors" if sh.get("tried") else "")
    return [f"P1 certified: {p1['safe_cells']} safe cells = {p1['safe_percent']:.2f} %"
            f"   (sampled U, unsound: {sampled_p1_percent:.2f} %){note}",
            f"P2 certified: {conv}{unsafe}",
            f"certified cells: {c['certified_cells']}" + (f" ({proofs})" if proofs else "")
            + (f"; not certified: {why}" if why else "") + sharpened + tightened]
