"""`make run`: the main job, end to end, on the embedded default network.

1. the certified analysis (``reach certify``): the ∞ Hz analysis, sound control bounds per cell
   (which are also a complete 1 Hz baseline run), U proven from them, refinement and the
   checker's re-bloat, so every cell counted safe has a proven U and a sound reach step
   (32 × 32 cells by default; ``--grid 128x128`` is the paper's full grid);
2. the export of every cell's conformance query as a VNN-COMP benchmark (``vnngen export``);
3. ``checker`` on an evenly spread sample of those queries (``checker batch``): the sampled U
   of the analysis is never called sound, and here is why (it is broken on some cells);
4. the report (``reach report``: the certified P1 first, the sampled one and the 1 Hz baseline
   beside it) and the summary (``reach summary``).

Front end only: each step is the public CLI of its package called in-process, so this file shows
a user exactly which commands to type for each step. A step that fails stops the job with its
exit status; a killed job resumes (every stage keeps its finished cells, exports are atomic).
"""
from __future__ import annotations

import csv
import os
import sys
import time
from collections.abc import Callable

__all__ = ["main"]

# The 32 x 32 cells are 16 times the paper's. On them a bounds tree per 2 x 2 block (the bounds'
# default, which pays on the paper's 128 x 128 cells) starts from boxes two cells wide in the
# states, where CROWN is far looser (on the earlier 256-wide default network, around the grid's
# centre at 250 boxes per cell and side: mean bound width 10.2 deg with 2 x 2 blocks against 3.6
# with a tree per cell, sampled range 1.7). So the job runs a tree per cell at certify's
# first-pass budget (250). On the default network (generator width 64, docs/default-network.md)
# that budget gives bounds within ~0.2-0.3 deg of the sampled range and a proven U 1.7-3 times
# the sampled one, enough for a certified P1 within a point of the sampled P1 with nothing left
# for the refine and checker stages (docs/benchmarks-history.md, "main job"). The paper's sampling (300
# simulations, 10,000 regression samples a cell) is kept: the ∞ Hz analysis of the whole grid
# is ~30 s of CPU on this network, so fewer samples would buy nothing worth a moved P1.
MAIN_JOB_MAX_BOXES = 0          # 0: certify's own first-pass budget (250)
MAIN_JOB_BLOCK_SIDE = 1         # a bounds tree per cell (module comment above)
MAIN_JOB_REFINE_CELLS = 32      # the loosest cells refined with MAIN_JOB_REFINE_BOXES
MAIN_JOB_REFINE_BOXES = 1000
MAIN_JOB_LOOSE_CELLS = 32       # the loosest cells refined before U is proven (stage 2)
# The checker's budget is work (boxes), not seconds: a 20 s limit made one cell's U differ
# between a loaded and an idle run; 12,000 boxes are about 20 s of this network's proofs on
# an idle core, and the time limit stays only as a guard against a hang.
MAIN_JOB_CHECKER_BOXES = 12000
MAIN_JOB_CHECKER_GUARD_S = 120.0


def _step(title: str, fn: Callable[[list[str]], int], argv: list[str]) -> None:
    """Run one CLI step, echoing the equivalent shell command; stop the job if it fails."""
    name = fn.__module__.split(".")[0]
    print(f"\n== {title}\n$ {name} {' '.join(argv)}", flush=True)
    t0 = time.perf_counter()
    rc = fn(argv)
    print(f"-- {title}: {'ok' if rc == 0 else f'exit {rc}'} in {time.perf_counter() - t0:.0f} s",
          flush=True)
    if rc != 0:
        raise SystemExit(rc)


def _sample_instances(bench_dir: str, n: int) -> tuple[str, list[str]]:
    """Write ``sample.csv`` (n instances spread evenly over the pool); return it and the cells."""
    pool = os.path.join(bench_dir, "pool.csv")
    if not os.path.exists(pool):
        pool = os.path.join(bench_dir, "instances.csv")
    with open(pool, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r]
    stride = max(1, len(rows) // max(1, n))
    chosen = rows[::stride][:n]
    out = os.path.join(bench_dir, "sample.csv")
    tmp = out + ".tmp"
    with open(tmp, "w", newline="") as fh:
        csv.writer(fh).writerows(chosen)
    os.replace(tmp, out)
    cells = [os.path.basename(r[1]).split(".")[0] for r in chosen]   # vnnlib/cell_<k>.vnnlib
    return out, cells


def main(argv: list[str] | None = None) -> int:
    """Parse the job's few knobs and run the five steps."""
    from checker.cli_args import OneLineParser      # usage errors in one line, as every CLI

    ap = OneLineParser(
        prog="python -m nncs.main_job",
        description=__doc__.split("\n\n")[0],
        epilog="The full paper-sized grid: python -m nncs.main_job --grid 128x128 "
               "(about the full-grid time in BENCHMARKS.md).")
    ap.add_argument("--out", default="runs/default", help="run folder (default runs/default)")
    ap.add_argument("--grid", default="32x32", help="cells per state (default 32x32)")
    ap.add_argument("--network", default=None, help="controller ONNX (default: embedded)")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                    help="worker processes for the analysis (default: all cores)")
    ap.add_argument("--check", type=int, default=6,
                    help="how many exported queries checker decides (default 6)")
    ap.add_argument("--timeout", type=float, default=MAIN_JOB_CHECKER_GUARD_S,
                    help="checker time limit per query in seconds, a guard against a hang "
                    f"(default {MAIN_JOB_CHECKER_GUARD_S:g}; --checker-boxes decides)")
    ap.add_argument("--checker-boxes", type=int, default=MAIN_JOB_CHECKER_BOXES,
                    help="checker branch-and-bound boxes per query, then undecided: a work "
                    "budget, so the verdicts do not depend on machine load (default "
                    f"{MAIN_JOB_CHECKER_BOXES})")
    ap.add_argument("--max-boxes", type=int, default=MAIN_JOB_MAX_BOXES,
                    help="branch-and-bound budget per cell and side of the sound bounds "
                    "(default 0 = that of reach certify, 250; smaller is faster and looser)")
    args = ap.parse_args(argv)

    from checker.cli import main as checker_main
    from reach.cli.main import main as reach_main
    from vnngen.cli import main as vnngen_main

    net = ["--network", args.network] if args.network else []
    budget = ["--max-boxes", str(args.max_boxes)] if args.max_boxes else []
    bench = os.path.join(args.out, "benchmark")
    report = os.path.join(args.out, "report")
    _step("1/5 the certified analysis", reach_main,
          ["certify", args.out, "--grid", args.grid, "--workers", str(args.workers),
           "--checker-timeout", str(args.timeout), "--checker-max-boxes", str(args.checker_boxes),
           "--refine-max-boxes", str(MAIN_JOB_REFINE_BOXES),
           "--refine-max-cells", str(MAIN_JOB_REFINE_CELLS),
           "--loose-max-cells", str(MAIN_JOB_LOOSE_CELLS),
           "--block-side", str(MAIN_JOB_BLOCK_SIDE), *budget, *net])
    # the checker's sample is ours, not the export's: a resumed or repeated job drops it first
    # (the export refuses to delete files it did not write) and step 3 draws it again
    stale = os.path.join(bench, "sample.csv")
    if os.path.isfile(stale):
        os.remove(stale)
    _step("2/5 export the conformance queries", vnngen_main,
          ["export", "--run", args.out, "--cells", "all", "--out", bench, "--force"])
    sample, cells = _sample_instances(bench, args.check)
    _step(f"3/5 checker on {len(cells)} of them", checker_main,
          ["batch", sample, "--timeout", str(args.timeout),
           "--bab-max-boxes", str(args.checker_boxes)])
    _step("4/5 the report", reach_main,
          ["report", args.out, os.path.join(args.out, "bounds-1hz"), "--out", report])
    _step("5/5 summary", reach_main, ["summary", args.out])
    print(f"\nreport: {os.path.join(report, 'report.html')}\nbenchmark: {bench}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
