"""Sound cell bounds at several budgets against gradient search, as a full-grid run forms them.

Not part of ``make bench`` (about 0.2-0.35 CPU-s per cell and budget). Draws the 128 random
cells of :mod:`perf.bounds_vs_pgd` (seed 0 over the whole 128 x 128 grid), adds the other cells
of each one's aligned 2 x 2 block (a full-grid run bounds whole blocks with one tree each, a
lone cell gets a tree of its own, so bounding the drawn cells alone would measure another
algorithm), bounds them at each budget given, and prints one JSON line per budget: CPU seconds
per cell, the width minus the largest range PGD (64 restarts a side) and the samples find on
the drawn cells (mean, median, p90, max; a negative value would be unsound and is counted),
and the share of all bounded cells more than 0.5 deg wider than their sampled range (what
``reach certify``'s loosest-cells pass would refine).

    OPENBLAS_NUM_THREADS=1 python -m perf.bounds_budget_vs_pgd 250 500
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

NETWORK = "../shared/taxinet/AllInOne.onnx"


def drawn_cells_and_blocks(system, n_cells: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(the drawn cells, sorted; every cell of their 2 x 2 blocks, in block order)."""
    from reach.engine.bounds.block_bab import block_order

    grid = system.grid
    pick = np.sort(np.random.default_rng(seed).choice(np.arange(grid.n_cells), n_cells,
                                                       replace=False))
    cells: set[int] = set()
    for k in pick:
        i, j = grid.index_of(int(k))
        cells |= {grid.flat_of((2 * (i // 2) + a, 2 * (j // 2) + c))
                  for a in (0, 1) for c in (0, 1)}
    return pick, np.array(block_order(sorted(cells), grid, 2))


def measure(budgets: list[int], network: str = NETWORK, n_cells: int = 128) -> list[dict]:
    """One dict of figures per budget (module docstring)."""
    import torch

    from perf.pgd_range import pgd_range
    from reach.base.options import ControlBoundsOptions
    from reach.engine.bounds.control_bounds import (input_boxes, compute_control_bounds,
                                                    network_bounder)
    from reach.engine.abstraction.network_eval import NetworkEvaluator
    from reach.systems.registry import build_system
    from reach.systems.inputs import load_controller

    torch.set_num_threads(1)
    system = build_system("taxinet", (128, 128))
    net = load_controller(network, system)
    ev, bd = NetworkEvaluator(net), network_bounder(net)
    pick, cells = drawn_cells_and_blocks(system, n_cells)
    position = {int(k): n for n, k in enumerate(cells)}
    at = np.array([position[int(k)] for k in pick])
    p_lo, p_hi = pgd_range(net, input_boxes(system, pick))
    compute_control_bounds(system, ev, cells[:4], ControlBoundsOptions(), bd)   # compile
    out = []
    for budget in budgets:
        c0 = time.process_time()
        b = compute_control_bounds(system, ev, cells,
                                   ControlBoundsOptions(max_boxes_per_cell=budget), bd)
        cpu = time.process_time() - c0
        seen = np.maximum(p_hi, b.sampled_hi[at]) - np.minimum(p_lo, b.sampled_lo[at])
        excess = b.width[at] - seen
        loose = b.width - (b.sampled_hi - b.sampled_lo)
        out.append({"boxes": budget, "cells_bounded": int(cells.size),
                    "cpu_s_per_cell": round(cpu / cells.size, 4),
                    "width_minus_seen_mean": round(float(excess.mean()), 4),
                    "median": round(float(np.median(excess)), 4),
                    "p90": round(float(np.quantile(excess, 0.9)), 4),
                    "max": round(float(excess.max()), 4),
                    "narrower_than_seen": int(np.sum(excess < 0)),
                    "loose_over_0.5_share": round(float(np.mean(loose > 0.5)), 4),
                    "mean_width": round(float(b.width[at].mean()), 4)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("budgets", type=int, nargs="+", help="boxes per cell and side")
    ap.add_argument("--network", default=NETWORK)
    ap.add_argument("--cells", type=int, default=128, help="cells drawn (default 128)")
    args = ap.parse_args(argv)
    for row in measure(args.budgets, args.network, args.cells):
        print(json.dumps(row), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
