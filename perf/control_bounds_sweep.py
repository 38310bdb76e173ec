"""Tightness of the sound control bounds for several option sets, on the bench's 32 cells.

    python -m perf.control_bounds_sweep '{}' '{"alpha_steps": 20}' '{"max_boxes_per_cell": 400}'

Each argument is a JSON object of :class:`ControlBoundsOptions` fields (``{}`` = the defaults),
plus optionally ``"alpha_lr"``: the alpha-CROWN step size (``checker.crown_jit.ALPHA_LR``,
not an option of a run). All sets run in this one process, one after the other, on the cells of
``perf.bench_control_bounds`` with one PGD search (``perf.pgd_range``) shared by all. Printed
per set, one JSON line: boxes and alpha-refined leaf sides per cell, mean width, mean width
minus the largest range PGD and the samples find, mean gap (bound minus best value found) and
CPU seconds per cell (noisy when the machine is loaded: compare CPU with whole processes, as
the bench does; the widths are deterministic).
"""
from __future__ import annotations

import json
import sys
import time


def main(argv: list[str]) -> int:
    """Print one JSON line per option set given in ``argv``."""
    import numpy as np
    import torch

    from checker import crown_jit
    from perf.bench_control_bounds import NET, _cells
    from perf.pgd_range import pgd_range
    from reach.base.options import ControlBoundsOptions
    from reach.engine.bounds.control_bounds import (input_boxes, compute_control_bounds,
                                                    network_bounder)
    from reach.engine.abstraction.network_eval import NetworkEvaluator
    from reach.passes.fixed import load_controller
    from reach.systems.registry import build_system

    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv else 2
    torch.set_num_threads(1)
    system = build_system("taxinet", (128, 128))
    net = load_controller(str(NET), system)
    ev, bd = NetworkEvaluator(net), network_bounder(net)
    refined = [0]
    plain_refine = bd.refine

    def counting_refine(lo, hi, known, steps, side):
        refined[0] += lo.shape[0]
        return plain_refine(lo, hi, known, steps, side)
    bd.refine = counting_refine
    cells = np.array(_cells(system))
    p_lo, p_hi = pgd_range(net, input_boxes(system, cells))
    defaults = list(crown_jit.bound_rows_known.__defaults__)
    compute_control_bounds(system, ev, cells[:4], ControlBoundsOptions(), bd)   # compile
    for spec in argv:
        kw = json.loads(spec)
        d = list(defaults)
        d[2] = float(kw.pop("alpha_lr", defaults[2]))        # alpha_lr's default
        crown_jit.bound_rows_known.__defaults__ = tuple(d)
        refined[0] = 0
        c0 = time.process_time()
        b = compute_control_bounds(system, ev, cells, ControlBoundsOptions(**kw), bd)
        cpu = (time.process_time() - c0) / cells.size
        seen = np.maximum(p_hi, b.sampled_hi) - np.minimum(p_lo, b.sampled_lo)
        gap = 0.5 * ((b.hi - b.sampled_hi) + (b.sampled_lo - b.lo))
        print(json.dumps({"options": spec, "boxes": b.boxes / cells.size,
                          "refined": refined[0] / cells.size,
                          "mean_width": round(float(b.width.mean()), 4),
                          "width_minus_pgd": round(float(np.mean(b.width - seen)), 4),
                          "mean_gap": round(float(gap.mean()), 4), "cpu_s": round(cpu, 4)}),
              flush=True)
    crown_jit.bound_rows_known.__defaults__ = tuple(defaults)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
