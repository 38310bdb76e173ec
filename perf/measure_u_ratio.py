"""Proven U from the cell bounds against the sampled U, constants and lines (manual measurement).

Not part of ``make bench`` (a γ touches 60-700 cells of the 128 x 128 grid, each needing
its sound bounds: minutes per γ on one core). For ``--cells N`` random cells (fixed seed) of
the paper network: the ∞ Hz pipeline's models (default options), then the sound control
bounds and lines (default options) of every whole 2 x 2 block touching each γ (clipped to
the grid), γ by γ, smallest first, saved to ``--out`` after each γ (``--resume`` goes on
from that file). Prints, per γ whose cells all have bounds, the width of the U proven from
the constant bounds and from the lines (with the constants), each over the stored sampled U,
and the medians; plus the user CPU per bounded cell (the machine may be shared: CPU, not
wall time).

    python -m perf.measure_u_ratio --cells 16 --out /tmp/u_ratio.json
"""
from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

NET = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "taxinet", "AllInOne.onnx")


def _blocks_of(grid, cells) -> list[int]:
    """The whole aligned 2 x 2 blocks containing ``cells``."""
    full = set()
    for k in cells:
        i, j = grid.index_of(int(k))
        for a in (0, 1):
            for b in (0, 1):
                full.add(grid.flat_of((2 * (i // 2) + a, 2 * (j // 2) + b)))
    return sorted(full)


def _ratios(system, models: list[dict], rec: dict) -> list[tuple]:
    """(id, cells, sampled U width, constant/sampled, lines/sampled) per complete γ."""
    from reach.engine.proofs.bounded_u import (clip_to_grid, residual_bounds_from_cells,
                                            residual_bounds_from_lines)
    from reach.engine.bounds.cell_lines import line_pair

    consts = {k: tuple(v["cb"]) for k, v in rec.items()}
    lines = {k: line_pair(v["lines"]) for k, v in rec.items()}
    rows = []
    for m in models:
        g = clip_to_grid(system.grid, np.asarray(m["gamma"]))
        cells, _ = system.grid.cells_touching(g)
        if any(k not in rec for k in cells):
            continue
        a, b = np.asarray(m["slope"]), m["intercept"]
        uc = residual_bounds_from_cells(system, g, a, b, consts)
        ul = residual_bounds_from_lines(system, g, a, b, lines, consts)
        ws = m["U"][1] - m["U"][0]
        rows.append((m["id"], len(cells), ws, (uc[1] - uc[0]) / ws, (ul[1] - ul[0]) / ws))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=16)
    ap.add_argument("--out", required=True)
    ap.add_argument("--resume", action="store_true")
    args = ap.parse_args()
    import torch

    from reach.engine.bounds.block_bab import block_order
    from reach.engine.cell_step import process_cells
    from reach.base.options import ControlBoundsOptions
    from reach.engine.bounds.control_bounds import compute_control_bounds, network_bounder
    from reach.engine.abstraction.network_eval import NetworkEvaluator
    from reach.engine.reach_step.reachability import ReachOptions
    from reach.base.options import PipelineOptions
    from reach.systems.registry import build_system
    from reach.systems.inputs import load_controller

    torch.set_num_threads(1)
    system = build_system("taxinet", (128, 128))
    grid = system.grid
    net = load_controller(NET, system)
    ev = NetworkEvaluator(net)
    if args.resume:
        d = json.load(open(args.out))
        models, rec = d["models"], {int(k): v for k, v in d["cells"].items()}
    else:
        cells = sorted(int(k) for k in np.random.default_rng(7).choice(grid.n_cells, args.cells,
                                                                       replace=False))
        models = [r.model() for r in process_cells(system, ev, cells, PipelineOptions(),
                                                   ReachOptions())]
        rec = {}
    bd, cpu, n = network_bounder(net), 0.0, 0
    for m in sorted(models, key=lambda m: len(grid.cells_touching(np.asarray(m["gamma"]))[0])):
        todo = [k for k in _blocks_of(grid, grid.cells_touching(np.asarray(m["gamma"]))[0])
                if k not in rec]
        todo = block_order(todo, grid, 2)
        for s in range(0, len(todo), 64):
            c0 = time.process_time()
            b = compute_control_bounds(system, ev, np.array(todo[s:s + 64]),
                                       ControlBoundsOptions(), bd)
            cpu, n = cpu + time.process_time() - c0, n + b.cells.size
            for i, k in enumerate(b.cells):
                rec[int(k)] = {"cb": [float(b.lo[i]), float(b.hi[i])],
                               "lines": b.lines.cell_dict(i)}
        with open(args.out + ".tmp", "w") as f:
            json.dump({"models": models, "cells": {str(k): v for k, v in rec.items()}}, f)
        os.replace(args.out + ".tmp", args.out)
        print(f"{m['id']}: {len(rec)} cells bounded, {cpu / max(n, 1):.3f} s CPU per cell",
              flush=True)
    rows = _ratios(system, models, rec)
    for r in rows:
        print(f"{r[0]}: {r[1]} cells, sampled U width {r[2]:.2f} deg, constant {r[3]:.2f}x, "
              f"lines {r[4]:.2f}x")
    if rows:
        arr = np.array([r[3:] for r in rows])
        print(f"{len(rows)} γ: median U / sampled U: constant {np.median(arr[:, 0]):.2f}x, "
              f"lines {np.median(arr[:, 1]):.2f}x")


if __name__ == "__main__":
    main()
