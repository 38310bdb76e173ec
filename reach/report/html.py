"""One self-contained HTML page for several runs: `reach report RUN... --out DIR`.

The page opens with the certified P1 map beside the sampled one for every run that
``reach verify`` or ``reach certify`` has proven cells of. It then holds the comparison table
(``table.py``) beside the paper's numbers, every figure of every run (``plots.py``; the PNGs
are embedded as base64 and also left in DIR), the parameters each run used (its stored
metadata: network and sha256, grid, options), and a section on every gap of more than 5 points
to the paper: causes detected from the runs themselves (incomplete run, other grid, sound
instead of sampled control bounds, ...) and, with ``--notes FILE``, the author's own
explanation (plain text, paragraphs separated by blank lines).

Front end: reads stores, writes DIR/report.html atomically (temp file, ``os.replace``).
"""
from __future__ import annotations

import base64
import datetime as _dt
import html
import json
import math
import os

from reach.report.plots import make_figures, p1_certified_vs_sampled
from reach.report.run_views import load_views
from reach.report.table import (GAP_POINTS, PAPER_P1, LoadedRun, RunRow, format_table,
                                missing_paper_columns, run_row, sort_rows)

__all__ = ["write_report", "gap_causes"]

_CSS = """body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;
text-align:left;font-size:90%}th{background:#eee}img{max-width:100%;border:1px solid #ddd;
margin:.5em 0}pre{background:#f6f6f6;padding:.6em;overflow-x:auto;font-size:85%}
.gap{color:#a00;font-weight:bold}.note{background:#fff8e0;padding:.5em 1em;border-left:4px solid
#e0b000}"""


def gap_causes(row: RunRow, run: LoadedRun) -> list[str]:
    """Causes of a gap to the paper that can be read off the run itself."""
    causes = []
    if row.cells_done < row.cells_total:
        causes.append(f"incomplete run: {row.cells_done} of {row.cells_total} cells computed; "
                      f"the missing cells count as unsafe, which lowers P1")
    if list(run.system.grid.shape) != [128, 128]:
        causes.append(f"grid {'x'.join(map(str, run.system.grid.shape))} instead of the "
                      f"paper's 128x128: larger cells give wider reach sets and fewer safe "
                      f"cells")
    if math.isfinite(row.hz):
        if row.control_bounds == "sound":
            causes.append("sound control intervals (verified bounds over cell x latents) are "
                          "wider than the paper's sampled ones, so each held-control reach "
                          "set is larger")
        causes.append("a cell is unsafe here when any time-interval set of the period leaves "
                      "the grid, not only the final set (stricter than the paper)")
    unres = sum(m.get("status") != "ok" for m in run.models)
    if unres:
        causes.append(f"{unres} cells unresolved (their sets never fitted; counted unsafe)")
    if math.isinf(row.hz) and not run.verified and row.cells_done == row.cells_total:
        from reach.report.gap import gap_breakdown    # P1 with one cause removed at a time
        for r in gap_breakdown(run.path)["rows"][1:]:
            if r["safe_percent"] is not None:
                causes.append(f"P1 of the graph with {r['name']}: {r['safe_percent']:.1f} % "
                              f"(diagnostic, see `reach gap`)")
    return causes


def _img(path: str) -> str:
    """<img> with the PNG inlined as base64."""
    with open(path, "rb") as fh:
        data = base64.b64encode(fh.read()).decode("ascii")
    return (f'<figure><img alt="{html.escape(os.path.basename(path))}" '
            f'src="data:image/png;base64,{data}"><figcaption>'
            f"{html.escape(os.path.basename(path))}</figcaption></figure>")


def _md_table_to_html(md: str) -> str:
    """The Markdown table of ``format_table`` as an HTML table."""
    lines = [ln for ln in md.splitlines() if ln.strip() and not set(ln) <= set("|-")]
    cells = [[c.strip() for c in ln.strip("|").split("|")] for ln in lines]
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cells[0])
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>"
                   for row in cells[1:])
    return f"<table><tr>{head}</tr>{body}</table>"


def _slug(path: str, used: set[str]) -> str:
    """A folder name for a run's figures, unique within the report."""
    base = os.path.basename(os.path.normpath(path)) or "run"
    name, i = base, 2
    while name in used:
        name, i = f"{base}-{i}", i + 1
    used.add(name)
    return name


def _certified_headline(loaded: list) -> list[str]:
    """The certified P1/P2 of each ∞ Hz run with proofs, before anything else."""
    from reach.results.summary import run_summary

    out = []
    for run in loaded:
        if not run.verified:
            continue
        s = run_summary(run.path)
        c = s.get("certified")
        if not c:
            continue
        why = ", ".join(f"{n} {r}" for r, n in c["not_certified"].items() if n) or "none"
        p2 = c["p2"]
        out.append(
            f"<p class='headline'><b>Certified P1: {c['p1']['safe_percent']:.1f} %</b> of the "
            f"cells of <code>{html.escape(run.path)}</code> ({c['certified_cells']} cells with a "
            f"proven U and a sound reach step; not certified: {html.escape(why)}). P2 on the "
            f"certified graph: {'converged at step ' + str(p2['converged_step']) if p2['converged'] else 'not converged'}"
            f"{', reaches an unsafe cell' if p2['reaches_unsafe'] else ''}. "
            f"Sampled U (unsound, for comparison): P1 {s['p1']['safe_percent']:.1f} %.</p>")
    return out


def _p1_side_by_side(loaded: list[LoadedRun], out_dir: str) -> list[str]:
    """For each run with verified fields: its certified P1 map beside the sampled one."""
    views: dict[str, dict[bool, LoadedRun]] = {}
    for run in loaded:
        views.setdefault(run.path, {})[run.verified] = run
    used: set[str] = set()
    return [_img(p1_certified_vs_sampled(
                v[True], v[False],
                os.path.join(out_dir, f"p1_certified_vs_sampled_{_slug(path, used)}.png")))
            for path, v in views.items() if True in v and False in v]


def write_report(runs: list[str], out_dir: str, notes: str | None = None,
                 cell: int | None = None, network: str | None = None,
                 extra_sections: list[tuple[str, str]] | None = None) -> str:
    """Build DIR/report.html for ``runs``; returns its path."""
    os.makedirs(out_dir, exist_ok=True)
    loaded = [v for r in runs for v in load_views(r)]
    rows = [run_row(r) for r in loaded]
    order = sorted(range(len(rows)), key=lambda i: (rows[i].hz, rows[i].verified_u))
    rows_sorted = sort_rows(rows)
    parts = [f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>nncs-conformance: "
             f"fixed frequency vs continuous time</title><style>{_CSS}</style></head><body>",
             "<h1>Fixed-frequency vs continuous-time verification (TaxiNet)</h1>",
             f"<p>Generated {_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M} UTC by "
             f"<code>reach report</code>. P1 = % of cells from which the closed loop provably "
             f"never leaves the grid; P2 = cells reachable from p in [-9, 9] m, θ in [-10, 10] "
             f"deg over 30 s. Paper: ArjomandBigdeli, Mata, Bak, <i>Verification of Neural "
             f"Network Control Systems in Continuous Time</i>.</p>",
             *_certified_headline(loaded),
             *_p1_side_by_side(loaded, out_dir),
             "<h2>The table</h2>", _md_table_to_html(format_table(rows_sorted)),
             "<p>Paper (P1 safe %): " + ", ".join(f"{lab} {v:.0f}" for _, lab, v in PAPER_P1)
             + ".</p>"]
    missing = missing_paper_columns(rows)
    if missing:
        parts.append(f"<p class='note'>Columns of the paper not produced in this report: "
                     f"{html.escape(', '.join(missing))}.</p>")
    parts.append("<h2>Gaps of more than 5 points to the paper</h2>")
    gaps = [(rows[i], loaded[i]) for i in order
            if rows[i].gap_points is not None and abs(rows[i].gap_points) > GAP_POINTS]
    if not gaps:
        parts.append("<p>None.</p>")
    for row, run in gaps:
        items = "".join(f"<li>{html.escape(c)}</li>" for c in gap_causes(row, run))
        parts.append(f"<p class='gap'>{html.escape(row.label)}: {row.p1_safe_percent:.1f} % vs "
                     f"paper {row.paper_p1_percent:.0f} % ({row.gap_points:+.1f} points)</p>"
                     f"<ul>{items or '<li>no cause detected from the run itself</li>'}</ul>")
    if notes:
        with open(notes, encoding="utf-8") as fh:
            text = fh.read()
        parts.append("<h2>Notes</h2>" + "".join(
            f"<p>{html.escape(p.strip())}</p>" for p in text.split("\n\n") if p.strip()))
    for title, body in extra_sections or []:
        parts.append(f"<h2>{html.escape(title)}</h2><pre>{html.escape(body)}</pre>")
    used: set[str] = set()
    # the certified (verified-U) views first: their P1 map is what the analysis has proven
    order = sorted(order, key=lambda i: not loaded[i].verified)
    for i in order:
        run, row = loaded[i], rows[i]
        sub = os.path.join(out_dir, _slug(run.path + ("-verified" if run.verified else ""),
                                          used))
        figs = make_figures(run, sub, cell=cell, network=network)
        parts.append(f"<h2>Run {html.escape(row.label)}: <code>{html.escape(run.path)}</code>"
                     f"</h2>")
        parts.extend(_img(f) for f in figs)
        meta = {k: v for k, v in run.meta.items() if k != "format"}
        parts.append("<h3>Parameters</h3><pre>" + html.escape(json.dumps(meta, indent=1,
                                                                          sort_keys=True))
                     + "</pre>")
    parts.append("</body></html>")
    path = os.path.join(out_dir, "report.html")
    tmp = path + ".tmp"
    with open(tmp, "w", encoding="utf-8") as fh:
        fh.write("\n".join(parts))
    os.replace(tmp, path)
    return path
