"""`reach` subcommands of the report: table, plot, report, gap, bounds-check, bounds-compare.

Registered by ``reach/cli/main.py`` (``add_subcommands``, ``COMMANDS``), so that module stays the one
entry point and error boundary. Front end only: parse, call the report library, print; it runs
no driver (``reach run --hz`` lives in ``reach/cli/main.py``).
"""
from __future__ import annotations

import argparse
import json
import os

from checker.errors import InputError

__all__ = ["add_subcommands", "COMMANDS"]

_EPILOG_TABLE = """\
examples:
  reach table runs/hz1 runs/hz2 runs/hz10 runs/hz100 runs/paper runs/paper-verified
  reach table runs/* --json

Frequencies come from each run's metadata (`reach run --hz F`; no --hz = ∞ Hz). P2 runs over
30 s of physical time: 30 graph steps at ∞ Hz, round(30 F) control periods at F Hz.
Paper (P1 safe %): 1 Hz 90, 2 Hz 89, 10 Hz 76, 100 Hz 0, ∞ 84, ∞ with verified U 83.
"""


def add_subcommands(sub: argparse._SubParsersAction) -> None:
    """Add table, plot, report and bounds-check to the `reach` subparsers."""
    t = sub.add_parser("table", help="the paper's table: P1/P2/time per run beside the paper",
                       description="One row per run: frequency, P1 safe % (and the paper's), "
                       "P2 converged and cells, control-bound mode, wall time.",
                       epilog=_EPILOG_TABLE, formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("runs", nargs="+", metavar="RUN", help="run folders")
    t.add_argument("--json", action="store_true", help="print a JSON list of rows")

    p = sub.add_parser("plot", help="PNG figures of a run (P1 map, P2 snapshots, a cell, models)",
                       description="Writes p1_map.png, p2_snapshots.png, cell_<k>.png and "
                       "linear_models.png into DIR (p [m] on x, θ [deg] on y; at ∞ Hz "
                       "cell_<k>.png shows the cell's reach sets over the 1 s step, a box per "
                       "0.01 s and the final set, inside γ with simulations on top), and for a "
                       "fixed-frequency run with sound control bounds control_bounds.png "
                       "(interval width and its excess over the range seen, per cell).",
                       epilog="example: reach plot runs/paper --out figs/paper --cell cell_8256")
    p.add_argument("run", metavar="RUN", help="run folder")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the PNGs")
    p.add_argument("--cell", default=None, help="cell of the one-cell figure (default: middle)")
    p.add_argument("--network", default=None, help="network, if not at the run's recorded path")

    r = sub.add_parser("report", help="one self-contained HTML page: table, figures, parameters",
                       description="DIR/report.html: first the certified P1 map beside the "
                       "sampled one (runs with verified fields), then the table beside the "
                       "paper, every "
                       "figure of every run (embedded), the parameters of each run and the "
                       "causes of every gap > 5 points.",
                       epilog="example: reach report runs/hz1 runs/hz10 runs/paper --out report "
                       "--notes notes.txt")
    r.add_argument("runs", nargs="+", metavar="RUN", help="run folders")
    r.add_argument("--out", required=True, metavar="DIR", help="output folder")
    r.add_argument("--notes", default=None, help="text file with the author's explanations")
    r.add_argument("--cell", default=None, help="cell of the one-cell figures")
    r.add_argument("--network", default=None, help="network, if not at the runs' recorded path")
    r.add_argument("--bounds-check", dest="bounds_check", type=int, default=0, metavar="N",
                   help="also cross-check each fixed-frequency run's control bounds at N random "
                   "points (as `reach bounds-check`; default 0 = skip)")

    g = sub.add_parser("gap", help="why P1 differs from the paper: P1 of relaxed graphs",
                       description="Rebuild the cell graph of an ∞ Hz run with one cause of "
                       "loss removed at a time (the paper's final-set grid rule; unresolved "
                       "cells given their sampled successors; the purely sampled graph) and "
                       "print P1 of each. Diagnostics only: the first row is the result.",
                       epilog="example: reach gap runs/paper --json")
    g.add_argument("run", metavar="RUN", help="complete ∞ Hz run folder")
    g.add_argument("--sampled-from", dest="sampled_from", default=None, metavar="RUN2",
                   help="take the sampled successors from RUN2, a run with the same network, "
                   "grid and simulation options (for runs made before they were stored)")
    g.add_argument("--json", action="store_true", help="print JSON")

    b = sub.add_parser("bounds-check", help="cross-check a run's control bounds by sampling",
                       description="Evaluate the network at N random points (cell x latents) "
                       "of the run's cells and count values outside their cell's stored "
                       "control_bounds; prints the mean width. Sound bounds must give 0.",
                       epilog="example: reach bounds-check runs/hz10 --points 100000 --json")
    b.add_argument("run", metavar="RUN", help="run folder (made with --hz F)")
    b.add_argument("--points", type=int, default=100_000, help="random points (default 1e5)")
    b.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    b.add_argument("--network", default=None, help="network, if not at the run's recorded path")
    b.add_argument("--json", action="store_true", help="print JSON")
    add_bounds_compare(sub)


def add_bounds_compare(sub: argparse._SubParsersAction) -> None:
    """`reach bounds-compare A B`."""
    c = sub.add_parser("bounds-compare", help="two runs' control bounds on their common cells",
                       description="Mean / median width, share converged and seconds per cell "
                       "of two --hz runs' control bounds on the cells both hold, and which is "
                       "tighter where. Two sound runs must overlap on every cell: a disjoint "
                       "cell means one is unsound (exit 1).",
                       epilog="example: reach bounds-compare runs/sound_default/hz1 "
                       "runs/sound_s2/hz1 --json")
    c.add_argument("run_a", metavar="A", help="run folder (made with --hz F)")
    c.add_argument("run_b", metavar="B", help="another, same network and grid")
    c.add_argument("--json", action="store_true", help="print JSON")


def cmd_bounds_compare(args: argparse.Namespace) -> int:
    """`reach bounds-compare`."""
    from reach.report.bounds_compare import compare_bounds

    res = compare_bounds(args.run_a, args.run_b)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"{res['cells']} cells in common")
        for name in ("a", "b"):
            r = res[name]
            sec = r["mean_seconds_per_cell"]
            print(f"  {r['run']} ({r['mode']}): mean width {r['mean_width_deg']:.3f} deg, "
                  f"median {r['median_width_deg']:.3f}, converged "
                  f"{100 * r['converged_fraction']:.1f} %, "
                  + (f"{sec:.3f} s per cell" if sec is not None else "no timing"))
        print(f"  tighter: A in {res['a_tighter']} cells, B in {res['b_tighter']}; disjoint: "
              f"{res['disjoint']}" + (f" ({', '.join(res['disjoint_cells'])})"
                                      if res["disjoint"] else ""))
    return 1 if res["disjoint"] and res["both_sound"] else 0


def _cell_arg(run_dir: str, text: str | None) -> int | None:
    """Flat id of --cell (None when not given)."""
    if text is None:
        return None
    from reach.report.run_views import load_run
    from reach.systems.grid import parse_cell_id

    return parse_cell_id(text, load_run(run_dir).system.grid)


def cmd_table(args: argparse.Namespace) -> int:
    """`reach table`."""
    from reach.report.run_views import load_views
    from reach.report.table import format_table, missing_paper_columns, run_row, sort_rows

    rows = sort_rows([run_row(v) for r in args.runs for v in load_views(r)])
    if args.json:
        print(json.dumps([r.to_json() for r in rows], indent=1))
        return 0
    print(format_table(rows, markdown=False))
    missing = missing_paper_columns(rows)
    if missing:
        print(f"(paper columns without a run here: {', '.join(missing)})")
    return 0


def write_folder(out_dir: str, build) -> list[str]:
    """Run ``build(tmp)`` in a new temp folder beside ``out_dir``, then move its files into
    ``out_dir``; returns build's paths as they are in ``out_dir``.

    Why: a failure half-way (disk full, a bad run among several) must leave ``out_dir`` as it
    was: no empty folder, no half-written figure. A new ``out_dir`` is renamed in whole; into an
    existing one each file is ``os.replace``d (each atomic; other files there are kept).
    """
    import shutil
    import tempfile

    out_dir = os.path.abspath(out_dir)
    if os.path.exists(out_dir) and not os.path.isdir(out_dir):
        raise InputError("is a file, not a folder", file=out_dir, where="--out",
                         fix="give a folder for the output (it is created if missing)")
    parent = os.path.dirname(out_dir)
    if not os.path.isdir(parent):
        raise InputError("the parent folder does not exist", file=parent, where="--out",
                         fix="create it first, or choose another --out")
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out_dir)}.tmp-", dir=parent)
    try:
        from checker.io.modes import umask_mode
        umask_mode(tmp, folder=True)                # a report is read by others
        paths = build(tmp)
        if not os.path.exists(out_dir):
            os.rename(tmp, out_dir)
        else:
            for root, _, files in os.walk(tmp):
                dest = os.path.join(out_dir, os.path.relpath(root, tmp))
                os.makedirs(dest, exist_ok=True)
                for f in files:
                    os.replace(os.path.join(root, f), os.path.join(dest, f))
        return [os.path.join(out_dir, os.path.relpath(os.path.abspath(p), tmp)) for p in paths]
    except OSError as exc:          # disk full, permissions: name --out, never the temp folder
        from checker.errors import os_error_input
        raise os_error_input(exc, out_dir) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def cmd_plot(args: argparse.Namespace) -> int:
    """`reach plot`."""
    from reach.report.plots import make_figures
    from reach.report.run_views import load_run

    cell = _cell_arg(args.run, args.cell)
    run = load_run(args.run)
    for path in write_folder(args.out, lambda d: make_figures(run, d, cell, args.network)):
        print(path)
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """`reach report`."""
    from reach.report.html import write_report

    cell = _cell_arg(args.runs[0], args.cell)
    extra = []
    if args.bounds_check < 0:
        raise InputError(f"--bounds-check must be >= 0 points, got {args.bounds_check}",
                         where="--bounds-check", fix="give a number of points, or 0 to skip")
    if args.bounds_check > 0:
        from reach.report.bounds_check import check_run
        from reach.report.run_views import load_run

        lines = []
        for run in args.runs:
            if not any(m.get("control_bounds") for m in load_run(run).models):
                continue
            res = check_run(run, args.bounds_check, network=args.network)
            lines.append(f"{run}: {res['mode']} bounds, {res['points']} points in "
                         f"{res['cells']} cells: {res['violations']} outside their cell's "
                         f"bounds (worst excess {res['worst_excess_deg']:.3g} deg), mean width "
                         f"{res['mean_width_deg']:.3f} deg")
        extra.append(("Cross-check of the control bounds (network at random points)",
                      "\n".join(lines) or "no run with control bounds"))
    if args.notes:
        try:
            with open(args.notes, encoding="utf-8") as fh:
                fh.read()
        except (OSError, UnicodeDecodeError) as exc:
            raise InputError(f"cannot read the notes ({type(exc).__name__})", file=args.notes,
                             where="--notes", fix="give a UTF-8 text file, or leave --notes "
                             "out") from None
    (path,) = write_folder(args.out, lambda d: [write_report(args.runs, d, args.notes, cell,
                                                             args.network, extra)])
    print(path)
    return 0


def cmd_gap(args: argparse.Namespace) -> int:
    """`reach gap RUN`: P1 of the run's graph and of graphs with one cause of loss removed."""
    from reach.report.gap import format_gap, gap_breakdown

    gap = gap_breakdown(args.run, args.sampled_from)
    print(json.dumps(gap, indent=1) if args.json else "\n".join(format_gap(gap)))
    return 0


def cmd_bounds_check(args: argparse.Namespace) -> int:
    """`reach bounds-check`."""
    from reach.report.bounds_check import check_run

    res = check_run(args.run, args.points, args.seed, args.network)
    if args.json:
        print(json.dumps(res, indent=1))
    else:
        print(f"{res['points']} points in {res['cells']} cells ({res['mode']} bounds): "
              f"{res['violations']} outside their cell's bounds (worst excess "
              f"{res['worst_excess_deg']:.3g} deg); mean width {res['mean_width_deg']:.3f} deg")
    return 0 if res["violations"] == 0 or res["mode"] != "sound" else 1


COMMANDS = {"table": cmd_table, "plot": cmd_plot, "report": cmd_report,
            "bounds-check": cmd_bounds_check, "gap": cmd_gap,
            "bounds-compare": cmd_bounds_compare}

