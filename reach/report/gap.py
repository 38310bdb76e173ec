"""Where the points of P1 go: the run's graph beside graphs with one cause of loss removed.

`reach gap RUN` answers "why is P1 lower than the paper's?" from the store alone. Each row
rebuilds the cell graph with one relaxation and recomputes P1 (the backward closure):

1. ``as computed``: the run's own sound graph (sampled U).
2. ``paper's grid rule``: a resolved cell is unsafe only when its *final* box leaves the grid
   (ours also flags any 0.01 s time-interval box that leaves it).
3. ``+ unresolved cells given their sampled successors``: row 2, and each unresolved cell
   takes the cells its simulated end points reach (unsafe if one ends outside the grid). This
   is what a perfect γ rule could at best give those cells.
4. ``sampled graph``: every cell takes the cells its simulated end points reach, with no reach
   set at all. No sound method can beat this by more than the sampling misses; the distance
   from row 1 to row 4 is the price of the abstraction (the fit's U, mostly latent noise, and
   the set over-approximation).

Rows 2-4 are diagnostics, never a result: only row 1 is sound (for the sampled U; `reach
verify` makes U sound). Rows 3-4 need the ``sim_successors`` the pipeline stores with each cell
since this module exists; older runs show them as not available.
"""
from __future__ import annotations

from dataclasses import dataclass

from reach.graph.cell_graph import CellGraph, safe_region
from reach.base.cells import cell_number
from checker.errors import InputError
from reach.store.run_store import RunStore
from reach.systems.grid import Grid

__all__ = ["GapRow", "gap_breakdown", "format_gap"]


@dataclass(frozen=True)
class GapRow:
    """P1 of one relaxed graph (``safe_percent`` None when the run lacks the data)."""

    name: str
    safe_cells: int | None
    safe_percent: float | None
    directly_unsafe: int | None


def _row(name: str, grid: Grid, succ: dict[int, list[int]], unsafe: set[int]) -> GapRow:
    p1 = safe_region(CellGraph(grid.n_cells, succ, frozenset(unsafe)))
    return GapRow(name, p1.safe, p1.percent, len(unsafe))


def _final_box_leaves(grid: Grid, stats: dict) -> bool:
    fb = stats.get("final_box")
    if fb is None:
        return True
    _, leaves = grid.cells_touching(fb)
    return leaves


# options that fix a cell's simulations: two runs agreeing on these (and on the network and
# grid) simulated every cell identically, whatever their γ rule or reach options
_SIM_KEYS = ("n_sims", "sim_time_s", "sim_step_s", "sim_method", "seed")


def _sampled_from(other_dir: str, meta: dict) -> list[dict]:
    """Stats of ``other_dir`` if its simulations are those of the run with ``meta``."""
    with RunStore.open(other_dir, read_only=True) as store:
        other = store.meta()
        stats = list(store.all_stats(other.get("options_hash", "")))
    same = (other.get("network_sha256") == meta["network_sha256"]
            and other.get("grid") == meta["grid"] and other.get("system") == meta["system"]
            and all(other.get("options", {}).get(k) == meta["options"].get(k) for k in _SIM_KEYS))
    if not same:
        raise InputError("its simulations differ from the run's (network, grid or "
                         "simulation options)", file=other_dir,
                         fix="give a run of the same network with the same --n-sims, "
                             "--sim-* and --seed")
    return stats


def gap_breakdown(run_dir: str, sampled_from: str | None = None) -> dict:
    """Rows 1-4 (see the module doc) for a complete ∞ Hz run, plus counts of cells per cause.

    ``sampled_from``: another run with the same simulations whose stored sampled successors
    stand in for this run's (for runs made before they were stored).
    """
    from reach.systems.registry import build_system

    with RunStore.open(run_dir, read_only=True) as store:
        meta = store.meta()
        if "options_hash" not in meta:
            raise InputError("the run has no metadata yet", file=store.path,
                             fix="run `reach run --out RUN` first")
        if meta.get("hz") not in (None, "inf"):
            raise InputError("`reach gap` reads ∞ Hz runs", file=store.path,
                             fix="give a run made without --hz")
        digest = meta["options_hash"]
        models = list(store.cells(digest))
        stats = list(store.all_stats(digest))
    grid = build_system(meta["system"], tuple(meta["grid"])).grid
    if len(models) != grid.n_cells:
        raise InputError(f"the run holds {len(models)} of {grid.n_cells} cells", file=run_dir,
                         fix="finish it first: run the same `reach run` again to resume")
    graph = CellGraph.from_models(grid, models)           # row 1: the run's own graph
    ids = [cell_number(m["id"]) for m in models]
    succ = graph.successors
    ok = {k for k, m in zip(ids, models) if m["status"] == "ok"}
    rows = [_row("as computed (sound for the sampled U)", grid, succ, set(graph.unsafe))]
    unsafe2 = {k for k, s in zip(ids, stats) if k not in ok or _final_box_leaves(grid, s)}
    rows.append(_row("paper's grid rule (final set only)", grid, succ, unsafe2))
    sim_stats = dict(zip(ids, stats))
    if sampled_from is not None:
        other = _sampled_from(sampled_from, meta)
        sim_stats = dict(enumerate(other)) if len(other) == grid.n_cells else {}
    have_sim = len(sim_stats) == grid.n_cells and all(
        "sim_successors" in s for s in sim_stats.values())
    if have_sim:
        sim = {k: list(sim_stats[k]["sim_successors"]) for k in ids}
        sim_out = {k for k in ids if sim_stats[k]["sim_leaves_grid"]}
        succ3 = {k: (succ[k] if k in ok else sim[k]) for k in ids}
        unsafe3 = {k for k in unsafe2 if k in ok} | {k for k in sim_out if k not in ok}
        rows.append(_row("+ unresolved cells given their sampled successors", grid, succ3,
                         unsafe3))
        rows.append(_row("sampled graph (simulated end points only; no reach sets)", grid, sim,
                         sim_out))
    else:
        for name in ("+ unresolved cells given their sampled successors",
                     "sampled graph (simulated end points only; no reach sets)"):
            rows.append(GapRow(name, None, None, None))
    n_succ = sorted(len(succ[k]) for k in ok)
    return {
        "run": run_dir, "cells": grid.n_cells,
        "unresolved": grid.n_cells - len(ok),
        "interval_only_grid_exits": len(graph.unsafe - unsafe2),
        "median_successors": n_succ[len(n_succ) // 2] if n_succ else None,
        "median_sampled_successors": (sorted(len(v) for v in sim.values())[len(sim) // 2]
                                      if have_sim else None),
        "rows": [row.__dict__ for row in rows],
    }


def format_gap(gap: dict, paper_percent: float = 84.0) -> list[str]:
    """Markdown lines: the rows beside the paper's P1."""
    lines = [f"P1 breakdown of {gap['run']} ({gap['cells']} cells; paper: {paper_percent:g} %)",
             "", "| graph | directly unsafe cells | P1 safe % |", "|---|---|---|"]
    for r in gap["rows"]:
        if r["safe_percent"] is None:
            lines.append(f"| {r['name']} | n/a (run predates stored sampled successors) | n/a |")
        else:
            lines.append(f"| {r['name']} | {r['directly_unsafe']} | {r['safe_percent']:.1f} |")
    lines += ["", f"unresolved cells: {gap['unresolved']}; cells flagged only by a time-interval "
              f"box leaving the grid: {gap['interval_only_grid_exits']}; median successors per "
              f"resolved cell: {gap['median_successors']}"
              + ("" if gap["median_sampled_successors"] is None else
                 f" (sampled: {gap['median_sampled_successors']})")]
    return lines
