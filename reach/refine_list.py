"""`reach refine-list RUN --u-from-bounds B ...`: which cells' control bounds to tighten next.

After ``reach verify RUN --u-from-bounds B``, a cell whose reach set with the proven U still
leaves its region is ``verified_unresolved``. Its U is the hull over the cells of its region of
the cells' sound bounds minus the linear model, so it is as loose as the loosest of them. This
command lists, over all such cells, the cells of their region (``verified_gamma``, the last γ the
pass tried) whose sound bounds lie more than ``--margin`` deg beyond the values the network was
seen to take there (:func:`reach.algorithms.bounded_u.loose_cells`), plus cells without bounds.
Refining exactly those (``reach run --hz 1 --cb-max-boxes 8000 --cells "$(cat FILE)"``) and
verifying again with both bounds runs is the loop that turns unresolved cells into verified.
A pure query: it writes nothing but the list (stdout, or ``--out`` via a temp file + rename).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from typing import Any

from reach.cells import cell_number
from reach.errors import InputError
from reach.store import RunStore

__all__ = ["add_parser", "cmd_refine_list", "cells_to_refine", "seen_ranges"]


def seen_ranges(runs: list[str]) -> dict[int, tuple[float, float]]:
    """Per cell, the hull of the network values the bounds runs saw (``control_bounds_sampled``)."""
    seen: dict[int, tuple[float, float]] = {}
    for run in runs:
        with RunStore.open(run) as st:
            models = list(st.cells(st.meta().get("options_hash")))
        for m in models:
            s = m.get("control_bounds_sampled")
            if s is None:
                continue
            k = cell_number(m["id"])
            lo, hi = float(s[0]), float(s[1])
            if k in seen:
                lo, hi = min(lo, seen[k][0]), max(hi, seen[k][1])
            seen[k] = (lo, hi)
    return seen


def add_parser(sub: Any) -> None:
    """Register ``refine-list`` on ``reach``'s subparsers."""
    p = sub.add_parser(
        "refine-list", help="cells whose control bounds keep verified-U cells unresolved",
        description="After `reach verify RUN --u-from-bounds B`: the cells, over the regions "
        "of RUN's verified_unresolved cells, whose sound bounds (from the B runs, intersected) "
        "lie more than --margin (output unit) beyond the network values seen there, plus cells "
        "without bounds. Refine them with a larger budget and verify again with both bounds runs.",
        epilog="example:\n  reach refine-list runs/vu --u-from-bounds runs/hz1 --out cells.txt\n"
               "  reach run --hz 1 --cb-max-boxes 8000 --cells \"$(cat cells.txt)\" "
               "--out runs/hz1_refined\n"
               "  reach verify runs/vu --u-from-bounds runs/hz1 --u-from-bounds runs/hz1_refined",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", metavar="RUN", help="run verified with --u-from-bounds")
    p.add_argument("--u-from-bounds", dest="u_from_bounds", action="append", required=True,
                   metavar="BOUNDS_RUN", help="the bounds run(s) the verify pass used")
    p.add_argument("--margin", type=float, default=0.1,
                   help="how far beyond the seen hull (network output unit: TaxiNet deg) makes a "
                   "cell loose (default 0.1)")
    p.add_argument("--out", default=None, metavar="FILE",
                   help="write the comma list here (default: stdout)")
    p.add_argument("--json", action="store_true", help="print counts and the list as JSON")


def cells_to_refine(run_dir: str, bounds_runs: list[str],
                    margin: float) -> tuple[list[int], dict]:
    """(cells whose bounds to refine, counts) for RUN's cell-bounds ``verified_unresolved`` cells.

    Over the region each such cell's pass last tried (``verified_gamma``), the cells whose sound
    bounds (``bounds_runs`` intersected) lie more than ``margin`` deg beyond the values the
    network was seen to take there, plus cells without bounds."""
    import numpy as np

    from reach.algorithms.bounded_u import loose_cells
    from reach.run_inputs import build_system
    from reach.verify_from_bounds import merge_sound_bounds

    if not (np.isfinite(margin) and margin >= 0):
        raise InputError(f"--margin must be a number >= 0, got {margin}", where="--margin",
                         fix="e.g. --margin 0.1")
    with RunStore.open(run_dir) as st:
        meta = st.meta()
        models = list(st.cells(meta.get("options_hash")))
    system = build_system(meta["system"], tuple(meta["grid"]))
    bounds, _ = merge_sound_bounds(bounds_runs, meta)
    seen = seen_ranges(bounds_runs)
    unresolved = [m for m in models if m.get("verified_status") == "verified_unresolved"
                  and m.get("verified_method") == "cell-bounds"]
    no_region = sum(m.get("verified_gamma") is None for m in unresolved)
    need: set[int] = set()
    for m in unresolved:
        if m.get("verified_gamma") is not None:
            need |= set(loose_cells(system, np.asarray(m["verified_gamma"]),
                                    np.asarray(m["slope"]), float(m["intercept"]), bounds, seen,
                                    margin))
    cells = sorted(need)
    return cells, {"unresolved": len(unresolved), "without_region": no_region,
                   "cells": len(cells), "margin_deg": margin}


def cmd_refine_list(args: argparse.Namespace) -> int:
    """Run ``refine-list``; 0 on success."""
    cells, summary = cells_to_refine(args.run, args.u_from_bounds, args.margin)
    no_region = summary["without_region"]
    text = ",".join(str(k) for k in cells)
    if args.out:
        d = os.path.dirname(os.path.abspath(args.out))
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".refine-list.")
        with os.fdopen(fd, "w") as f:
            f.write(text + "\n")
        os.replace(tmp, args.out)
    if args.json:
        print(json.dumps({**summary, "list": cells}, indent=1))
    else:
        if not args.out:
            print(text)
        note = (f" ({no_region} have no stored region: verify them again with this version)"
                if no_region else "")
        print(f"{len(cells)} cells to refine for {summary['unresolved']} unresolved cells{note}"
              + (f" -> {args.out}" if args.out else ""), flush=True,
              file=sys.stderr)
    return 0
