"""`make bench` section: the sound control bounds' algorithm, before and after.

Each configuration computes the sound control bounds of the same 32 AllInOne.onnx cells (8
random aligned 2 x 2 blocks, fixed seed) in a process of its own, one after the other, and
reports seconds per cell (the bounds only, after the kernel is compiled), boxes bounded per
cell, the mean and widest interval and the mean gap between the bound and the best network
value found (how far a sound end may lie beyond the true extreme), and the mean of the width
minus the largest range that PGD (``perf.pgd_range``, 64 restarts per side) and the
sampled points find in the cell (an upper bound of how much wider than the truth). Rows:

* ``per-cell trees, 2000, stuck 1, no inheritance``: what the sound bounds were before the
  block trees (``network_bounder(inherit=False)``, a tree per cell and side);
* block trees (``--cb-block-side 2``, both sides per tree, a 16 x 16 latent grid first, halves
  inheriting their parent's bounds, two output relaxations) at 400, 250 (the default) and 200
  boxes per cell and side.

Needs ../shared/taxinet/AllInOne.onnx (skipped with a note otherwise).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NET = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"
CONFIGS = (("per-cell trees, 2000 boxes, stuck 1, no inheritance (before)",
            dict(block_side=1, stuck_splits=1, max_boxes_per_cell=2000), False),
           ("2x2 block trees, 16x16 latent grid first, 400 boxes", dict(max_boxes_per_cell=400),
            True),
           ("**2x2 block trees, 16x16 latent grid first, 250 boxes (default)**", dict(), True),
           ("2x2 block trees, 16x16 latent grid first, 200 boxes", dict(max_boxes_per_cell=200),
            True))


def _cells(system) -> list[int]:
    import numpy as np

    rng = np.random.default_rng(5)
    out = []
    for b in rng.choice(64 * 64, 8, replace=False):
        i, j = divmod(int(b), 64)
        out += [system.grid.flat_of((2 * i + a, 2 * j + c)) for a in (0, 1) for c in (0, 1)]
    return out


def one(index: int) -> dict:
    """Run configuration ``index`` in this process; the figures as a dict."""
    import time

    import numpy as np
    import torch

    from reach.algorithms.control_bounds import (ControlBoundsOptions, compute_control_bounds,
                                                 network_bounder)
    from reach.algorithms.network_eval import NetworkEvaluator
    from reach.fixed_pipeline import load_controller
    from reach.pipeline import build_system

    torch.set_num_threads(1)
    _, kwargs, inherit = CONFIGS[index] if index >= 0 else ("", json.loads(
        os.environ["CB_BENCH_OPTIONS"]), True)
    system = build_system("taxinet", (128, 128))
    net = load_controller(str(NET), system)
    ev, bd = NetworkEvaluator(net), network_bounder(net, inherit=inherit)
    opts = ControlBoundsOptions(**kwargs)
    cells = np.array(_cells(system))
    compute_control_bounds(system, ev, cells[:1], opts, bd)       # compile, warm
    t0, c0 = time.perf_counter(), time.process_time()
    b = compute_control_bounds(system, ev, cells, opts, bd)
    sec, cpu = time.perf_counter() - t0, time.process_time() - c0
    gap = 0.5 * ((b.hi - b.sampled_hi) + (b.sampled_lo - b.lo))
    # the largest range PGD (and the sampled points) find: no sound interval is narrower
    from perf.pgd_range import pgd_range
    from reach.algorithms.control_bounds import _input_boxes

    p_lo, p_hi = pgd_range(net, _input_boxes(system, cells))
    seen = np.maximum(p_hi, b.sampled_hi) - np.minimum(p_lo, b.sampled_lo)
    return {"s_per_cell": sec / cells.size, "cpu_s_per_cell": cpu / cells.size, "boxes_per_cell": b.boxes / cells.size,
            "pgd_gap": float(np.mean(b.width - seen)),
            "mean_width": float(np.mean(b.width)), "max_width": float(np.max(b.width)),
            "mean_gap": float(np.mean(gap)), "converged": float(np.mean(b.converged))}


def run() -> str:
    head = "## control bounds: block trees against per-cell trees\n"
    if not NET.exists():
        return head + f"skipped: {NET} not present.\n"
    lines = [head, "Sound control bounds of the same 32 AllInOne.onnx cells (8 random aligned "
             "2x2 blocks), each configuration in its own process, one after the other, "
             "`OPENBLAS_NUM_THREADS=1`, one thread. Gap = bound minus the best network value "
             "found, mean of both ends.\n",
             "| configuration | s per cell | boxes per cell | mean width [deg] | widest [deg] | "
             "mean gap [deg] | width − PGD range [deg] | converged |",
             "|---|---|---|---|---|---|---|---|"]
    base = None
    for i, (label, _, _) in enumerate(CONFIGS):
        out = subprocess.run([sys.executable, "-m", "perf.bench_control_bounds",
                              "--one", str(i)], check=True, cwd=ROOT, capture_output=True,
                             text=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        base = base or r["s_per_cell"]
        lines.append(f"| {label} | {r['s_per_cell']:.3f} ({base / r['s_per_cell']:.1f}x) | "
                     f"{r['boxes_per_cell']:.0f} | {r['mean_width']:.2f} | "
                     f"{r['max_width']:.1f} | {r['mean_gap']:.2f} | {r['pgd_gap']:.2f} | "
                     f"{r['converged']:.0%} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--one":
        print(json.dumps(one(int(sys.argv[2]))))
    else:
        print(run())
