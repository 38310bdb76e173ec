"""Front end of `reach refine-list`: its flags and its output (the query: :mod:`reach.passes.refine`).

Writes nothing but the list: stdout, or ``--out`` via a temp file + rename.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from typing import Any

from reach.passes.refine import cells_to_refine

__all__ = ["add_parser", "cmd_refine_list"]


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


def cmd_refine_list(args: argparse.Namespace) -> int:
    """Run ``refine-list``; 0 on success."""
    cells, summary = cells_to_refine(args.run, args.u_from_bounds, args.margin)
    no_region = summary["without_region"]
    text = ",".join(str(k) for k in cells)
    if args.out:
        d = os.path.dirname(os.path.abspath(args.out))
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".refine-list.")
        from checker.io.modes import umask_mode
        umask_mode(fd)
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
