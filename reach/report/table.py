"""The paper's comparison table: one row per run, beside the paper's numbers.

A run is a folder made by ``reach run`` (∞ Hz, ``reach/passes/analysis.py``) or ``reach run --hz F``
(fixed frequency, ``reach/passes/fixed.py``). An ∞ Hz run on which ``reach verify`` ran also
gives the "∞ with verified U" column: its graph uses the verified successors only
(``reach.passes.verify.verified_graph``; cells without verified fields count as unsafe). Everything is read from the run's store and recomputed from the stored cell
graph: P1 (safe %) by the backward closure, P2 by forward reach over 30 s of physical time
(``round(30·f)`` graph steps at f Hz, 30 steps of 1 s at ∞ Hz). The run folder is read by
``reach.report.run_views``.

The paper's table (P1 safe %): 1 Hz 90, 2 Hz 89, 10 Hz 76, 100 Hz 0, ∞ 84, ∞ with verified U 83.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from reach.graph.cell_graph import CellGraph, forward_reach, initial_cells, safe_region
from reach.base.options import GraphOptions

__all__ = ["PAPER_P1", "GAP_POINTS", "LoadedRun", "RunRow", "run_row", "has_verified",
           "format_table", "paper_key", "sort_rows", "missing_paper_columns", "successor_matrix",
           "p2_sets"]

# (key, label, P1 safe %) of the paper's table, in its column order
PAPER_P1: list[tuple[str, str, float]] = [
    ("1", "1 Hz", 90.0), ("2", "2 Hz", 89.0), ("10", "10 Hz", 76.0), ("100", "100 Hz", 0.0),
    ("inf", "∞ Hz", 84.0), ("inf-verified", "∞ Hz, verified U", 83.0)]
GAP_POINTS = 5.0   # a gap above this many points must be explained in the report


@dataclass
class LoadedRun:
    """A run's metadata, system, cell models and derived graph."""

    path: str
    meta: dict
    system: object
    models: list[dict]
    stats: list[dict]
    hz: float
    verified: bool
    graph: CellGraph
    graph_options: GraphOptions


@dataclass
class RunRow:
    """One row of the table."""

    run: str
    label: str
    hz: float                    # math.inf for the continuous method
    verified_u: bool
    control_bounds: str          # "sound", "sampled (unsound)" or "-" (∞ Hz)
    grid: list[int]
    cells_done: int
    cells_total: int
    p1_safe_cells: int
    p1_safe_percent: float
    paper_p1_percent: float | None
    gap_points: float | None
    p2_steps: int
    p2_converged: bool
    p2_converged_step: int | None
    p2_converged_s: float | None
    p2_cells: int                # cells in the last P2 set
    p2_reaches_unsafe: bool
    wall_seconds: float | None
    wall_kind: str               # "wall" or "sum of cell seconds"

    def to_json(self) -> dict:
        """Plain JSON (∞ as the string 'inf')."""
        d = asdict(self)
        d["hz"] = "inf" if math.isinf(self.hz) else self.hz
        return d


def has_verified(models: list[dict]) -> bool:
    """Did ``reach verify`` write verified fields into some cell of this run?"""
    return any(m.get("verified_status") is not None for m in models)


def paper_key(hz: float, verified: bool) -> str | None:
    """The paper column a run corresponds to (None if the paper has no such column)."""
    if math.isinf(hz):
        return "inf-verified" if verified else "inf"
    key = f"{hz:g}"
    return key if any(k == key for k, _, _ in PAPER_P1) else None


def run_row(run: LoadedRun) -> RunRow:
    """P1, P2 and timing of one run, with the paper's number beside it."""
    p1 = safe_region(run.graph)
    p2 = forward_reach(run.graph, initial_cells(run.system.grid, run.graph_options),
                       run.graph_options)
    key = paper_key(run.hz, run.verified)
    paper = {k: v for k, _, v in PAPER_P1}.get(key) if key else None
    if run.system.paper_p1_percent is None:     # the paper's numbers are TaxiNet's only
        paper = None
    label = {k: lab for k, lab, _ in PAPER_P1}.get(key, f"{run.hz:g} Hz") if key else \
        f"{run.hz:g} Hz"
    mode = run.meta.get("control_bounds_mode")
    cb = "-" if mode is None else ("sound" if mode == "sound" else "sampled (unsound)")
    cbo = run.meta.get("options", {}).get("control_bounds", {})
    if mode == "sound" and cbo:      # the budget decides how tight "sound" is: say it
        cb += (f" (tol {cbo.get('tolerance_deg', 0.05):g} deg, "
               f"{cbo.get('max_boxes_per_cell')} boxes"
               + (f", stuck {cbo['stuck_splits']}" if "stuck_splits" in cbo else "")
               + (f", blocks {cbo['block_side']}x{cbo['block_side']}" if "block_side" in cbo
                  else "")
               + (", line split" if cbo.get("line_split") else "")
               + (f", alpha {cbo['alpha_leaves']}x{cbo.get('alpha_steps', 0)}"
                  if "alpha_leaves" in cbo else "") + ")")
    if math.isinf(run.hz):          # the γ rule decides much of the ∞ Hz result: say which
        label += f" (γ {run.meta.get('options', {}).get('gamma_growth', 'uniform')})"
    if run.verified:                # and how U was made sound
        methods = {m.get("verified_method", "checker") for m in run.models}
        label += " [U: " + ", ".join("sound cell bounds" if x == "cell-bounds" else "checker"
                                     for x in sorted(methods)) + "]"
        if run.meta.get("certify"):  # made by `reach certify`: the run's proven result
            label = label.replace("verified U", "certified (verified U)")
    elif math.isinf(run.hz):
        label += " sampled U, unsound"
    period = 1.0 if math.isinf(run.hz) else 1.0 / run.hz
    if "wall_seconds" in run.meta:
        wall, kind = float(run.meta["wall_seconds"]), "wall"
    elif run.stats:
        wall, kind = float(sum(float(s.get("seconds", 0.0)) for s in run.stats)), \
            "sum of cell seconds"
    else:
        wall, kind = None, "-"
    return RunRow(
        run=run.path, label=label, hz=run.hz, verified_u=run.verified, control_bounds=cb,
        grid=list(run.meta.get("grid", [])), cells_done=len(run.models),
        cells_total=run.system.grid.n_cells, p1_safe_cells=p1.safe,
        p1_safe_percent=p1.percent, paper_p1_percent=paper,
        gap_points=None if paper is None else p1.percent - paper,
        p2_steps=run.graph_options.p2_steps, p2_converged=p2.converged,
        p2_converged_step=p2.converged_step,
        p2_converged_s=None if p2.converged_step is None else p2.converged_step * period,
        p2_cells=p2.cells_per_step[-1] if p2.cells_per_step else 0,
        p2_reaches_unsafe=p2.reaches_unsafe, wall_seconds=wall, wall_kind=kind)


def _fmt_time(s: float | None) -> str:
    """'12.3 s' / '4.5 min'."""
    if s is None:
        return "-"
    return f"{s:.1f} s" if s < 120 else f"{s / 60:.1f} min"


def format_table(rows: list[RunRow], markdown: bool = True) -> str:
    """The comparison as a Markdown table (or aligned plain text)."""
    head = ["frequency", "P1 safe % (ours)", "P1 safe % (paper)", "gap", "P2 (30 s)",
            "P2 cells", "control bounds", "cells done", "time", "run"]
    body = []
    for r in rows:
        p2 = (f"converged at {r.p2_converged_s:g} s" if r.p2_converged
              else f"not converged ({r.p2_steps} steps)")
        if r.p2_reaches_unsafe:
            p2 += ", reaches unsafe"
        body.append([r.label, f"{r.p1_safe_percent:.1f}",
                     "-" if r.paper_p1_percent is None else f"{r.paper_p1_percent:.0f}",
                     "-" if r.gap_points is None else f"{r.gap_points:+.1f}", p2,
                     str(r.p2_cells), r.control_bounds, f"{r.cells_done}/{r.cells_total}",
                     _fmt_time(r.wall_seconds) + ("" if r.wall_kind == "wall" else " (Σ cells)"),
                     r.run])
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(b) + " |" for b in body]
        return "\n".join(lines)
    widths = [max(len(x) for x in col) for col in zip(head, *body)]
    fmt = "  ".join("{:<%d}" % w for w in widths)
    return "\n".join(fmt.format(*line) for line in [head] + body)


def sort_rows(rows: list[RunRow]) -> list[RunRow]:
    """Rows in the paper's column order: finite frequencies rising, then ∞, then verified."""
    return sorted(rows, key=lambda r: (r.hz, r.verified_u))


def missing_paper_columns(rows: list[RunRow]) -> list[str]:
    """Labels of the paper's columns that no row covers."""
    have = {paper_key(r.hz, r.verified_u) for r in rows}
    return [lab for k, lab, _ in PAPER_P1 if k not in have]


def successor_matrix(graph: CellGraph):
    """Sparse (n, n) 0/1 matrix M with M[m, k] = 1 for every edge k -> m."""
    from scipy.sparse import csr_matrix

    rows, cols = [], []
    for k, succ in graph.successors.items():
        rows.extend(succ)
        cols.extend([k] * len(succ))
    data = np.ones(len(rows), dtype=np.int8)
    return csr_matrix((data, (rows, cols)), shape=(graph.n_cells, graph.n_cells))


def p2_sets(run: LoadedRun) -> list[np.ndarray]:
    """P2's reachable cell sets per graph step (boolean masks), up to the horizon or fixpoint."""
    m = successor_matrix(run.graph)
    cur = np.zeros(run.graph.n_cells, dtype=bool)
    cur[initial_cells(run.system.grid, run.graph_options)] = True
    out = [cur]
    for _ in range(run.graph_options.p2_steps):
        nxt = (m @ cur.astype(np.int32)) > 0
        if np.array_equal(nxt, cur):
            break
        out.append(nxt)
        cur = nxt
    return out
