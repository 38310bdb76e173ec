"""`make bench` section: the sound control bounds' algorithm, before and after.

Each configuration computes the sound control bounds of the same 32 AllInOne.onnx cells (8
random aligned 2 x 2 blocks, fixed seed) in a process of its own, one after the other, and
reports seconds per cell (the bounds only, after the kernel is compiled), boxes bounded per
cell, the mean and widest interval and the mean gap between the bound and the best network
value found (how far a sound end may lie beyond the true extreme), and the mean of the width
minus the largest range that PGD (``perf.pgd_range``, 64 restarts per side) and the
sampled points find in the cell (an upper bound of how much wider than the truth). Rows:

* block trees (``--cb-block-side 2``, both sides per tree, a 16 x 16 latent grid first, halves
  inheriting their parent's bounds, two output relaxations) as they were before the line
  split rule and the alpha-CROWN pass, at 250 boxes per cell and side;
* the same with split dimensions ranked by the leaves' CROWN line slopes (``line_split``);
* and with alpha-CROWN on the 50 worst open leaves per cell and side after the budget, 10
  steps (``alpha_leaves`` / ``alpha_steps``), at 250 boxes (``reach certify``'s first pass),
  400 and 500 (the default).

The PGD search runs once (the first configuration) and is shared through a temporary file.

Needs ../shared/taxinet/AllInOne.onnx (skipped with a note otherwise).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NET = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"
_OLD = dict(line_split=False, alpha_leaves=0, alpha_steps=0, max_boxes_per_cell=250)
CONFIGS = (("2x2 block trees, 250 boxes, gradient split, no alpha (before)", _OLD, True),
           ("2x2 block trees, 250 boxes, line split, no alpha",
            dict(alpha_leaves=0, alpha_steps=0, max_boxes_per_cell=250), True),
           ("2x2 block trees, 250 boxes, line split, alpha 50 x 10 (certify's first pass)",
            dict(max_boxes_per_cell=250), True),
           ("2x2 block trees, 400 boxes, line split, alpha 50 x 10",
            dict(max_boxes_per_cell=400), True),
           ("**2x2 block trees, 500 boxes, line split, alpha 50 x 10 (default)**", dict(), True))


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

    from reach.base.options import ControlBoundsOptions
    from reach.engine.bounds.control_bounds import compute_control_bounds, network_bounder
    from reach.engine.abstraction.network_eval import NetworkEvaluator
    from reach.passes.fixed import load_controller
    from reach.systems.registry import build_system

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
    from reach.engine.bounds.control_bounds import input_boxes

    cache = os.environ.get("CB_BENCH_PGD")     # run() shares one PGD search between processes
    if cache and os.path.exists(cache):
        with np.load(cache) as f:
            p_lo, p_hi = f["lo"], f["hi"]
    else:
        p_lo, p_hi = pgd_range(net, input_boxes(system, cells))
        if cache:
            np.savez(cache, lo=p_lo, hi=p_hi)
    seen = np.maximum(p_hi, b.sampled_hi) - np.minimum(p_lo, b.sampled_lo)
    return {"s_per_cell": sec / cells.size, "cpu_s_per_cell": cpu / cells.size,
            "boxes_per_cell": b.boxes / cells.size,
            "pgd_gap": float(np.mean(b.width - seen)),
            "mean_width": float(np.mean(b.width)), "max_width": float(np.max(b.width)),
            "mean_gap": float(np.mean(gap)), "converged": float(np.mean(b.converged))}


def run() -> str:
    head = "## control bounds: block trees, split rule and alpha-CROWN\n"
    if not NET.exists():
        return head + f"skipped: {NET} not present.\n"
    lines = [head, "Sound control bounds of the same 32 AllInOne.onnx cells (8 random aligned "
             "2x2 blocks), each configuration in its own process, one after the other, "
             "`OPENBLAS_NUM_THREADS=1`, one thread; CPU seconds of the bounds alone (the "
             "process's user + system time around `compute_control_bounds`, after the kernel "
             "is compiled). Gap = bound minus the best network value found, mean of both ends; "
             "width − PGD range = mean of the width minus the largest range PGD (64 restarts "
             "per side) and the samples find in the cell.\n",
             "| configuration | CPU s per cell | boxes per cell | mean width [deg] | widest [deg] | "
             "mean gap [deg] | width − PGD range [deg] | converged |",
             "|---|---|---|---|---|---|---|---|"]
    base = None
    load0 = os.getloadavg()[0]
    tmp = tempfile.mkdtemp()
    env = dict(os.environ, CB_BENCH_PGD=os.path.join(tmp, "pgd.npz"))
    for i, (label, _, _) in enumerate(CONFIGS):
        out = subprocess.run([sys.executable, "-m", "perf.bench_control_bounds",
                              "--one", str(i)], check=True, cwd=ROOT, capture_output=True,
                             text=True, env=env).stdout
        r = json.loads(out.strip().splitlines()[-1])
        base = base or r["cpu_s_per_cell"]
        cpu = r["cpu_s_per_cell"]
        lines.append(f"| {label} | {cpu:.3f} ({base / cpu:.1f}x) | "
                     f"{r['boxes_per_cell']:.0f} | {r['mean_width']:.2f} | "
                     f"{r['max_width']:.1f} | {r['mean_gap']:.2f} | {r['pgd_gap']:.2f} | "
                     f"{r['converged']:.0%} |")
    lines.insert(2, "Command: `OPENBLAS_NUM_THREADS=1 python -m perf.run_all --only "
                 f"control_bounds`; load average (1 min) {load0:.1f} at the start, "
                 f"{os.getloadavg()[0]:.1f} at the end.\n")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--one":
        print(json.dumps(one(int(sys.argv[2]))))
    else:
        print(run())
