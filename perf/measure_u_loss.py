"""Where the U proven from the cell bounds loses against the sampled U (manual measurement).

Not part of ``make bench`` (tens of seconds of CPU per γ). For each ``--cells`` cell of an
existing ∞ Hz run (``reach run`` or ``reach certify`` folder: its γ, a·s + b and sampled U),
the sound control bounds of every whole aligned block of cells touching γ (clipped to the
grid) are computed with ``--max-boxes`` and ``--block-side``, keeping the tree's leaves, and
the U over γ is printed four ways, each narrower than the one before:

* ``const``: from the per-cell constant bounds [φ_lo, φ_hi] (``residual_bounds_from_cells``);
* ``lines``: from the per-cell sound lines and the constants (``residual_bounds_from_lines``,
  what ``reach certify`` proves);
* ``pieces``: from every leaf's own CROWN line on leaf ∩ (γ × latents), float32 margin
  included (what the leaves hold before one line per cell is fitted to them);
* ``pieces, no float32 margin``: the same for the exact network only (NOT a bound of the
  float32 network: it shows the margin's share).

beside the sampled U and 2·10^5 dense residual samples of γ × latents. The user CPU of the
bounds is printed per bounded cell (the machine may be shared: CPU, not wall time).

    python -m perf.measure_u_loss RUN --cells 528,500 --max-boxes 250 --block-side 1
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np


def _blocks_of(grid, cells, side: int) -> list[int]:
    """The whole aligned blocks of ``side`` cells per state containing ``cells``."""
    import itertools

    full = set()
    for k in cells:
        idx = grid.index_of(int(k))
        for off in itertools.product(range(side), repeat=len(idx)):
            full.add(grid.flat_of(tuple(side * (i // side) + o for i, o in zip(idx, off))))
    return sorted(full)


def _pieces_u(leaves, c, gamma, a, b, with_margin: bool) -> tuple[float, float]:
    """U over γ from each leaf's line on leaf ∩ (γ × latents), corner logic (network units)."""
    gi = c.input_box(gamma)
    a_net = np.r_[np.zeros(c.n_latent), a * np.asarray(c.state_scale)]
    lo, hi = np.maximum(leaves.lo, gi[:, 0]), np.minimum(leaves.hi, gi[:, 1])
    ok = np.all(hi > lo, axis=1)
    out = []
    for row, sign in ((1, 1.0), (0, -1.0)):      # row 1: line <= φ; row 0: line <= -φ
        lin = leaves.lin[ok, row]
        coef = lin[:, :-1] - sign * a_net
        v = lin[:, -1] + np.minimum(coef * lo[ok], coef * hi[ok]).sum(axis=1)
        if with_margin:
            v = v - leaves.margin[ok]
        out.append(v.min())
    return float(out[0] - b), float(-out[1] - b)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", help="an ∞ Hz run folder")
    ap.add_argument("--cells", required=True, help="comma list of flat cell ids")
    ap.add_argument("--max-boxes", type=int, default=250)
    ap.add_argument("--block-side", type=int, default=2)
    args = ap.parse_args()
    import torch

    from reach.engine.bounds.block_bab import block_order, make_blocks
    from reach.engine.proofs.bounded_u import (clip_to_grid, residual_bounds_from_cells,
                                            residual_bounds_from_lines)
    from reach.engine.bounds.cell_lines import cell_lines_from_leaves
    from reach.base.options import ControlBoundsOptions
    from reach.engine.bounds.control_bounds import (input_boxes, network_bounder, sampled_bounds,
                                                    tree_bounds)
    from reach.engine.abstraction.network_eval import NetworkEvaluator
    from reach.systems.registry import build_system
    from reach.systems.inputs import load_controller
    from reach.store.run_store import RunStore

    torch.set_num_threads(1)
    with RunStore.open(args.run) as st:
        meta = st.meta()
        models = {int(m["id"].split("_")[1]): m for m in st.cells(meta["options_hash"])}
    system = build_system(meta.get("system", "taxinet"), tuple(meta["grid"]))
    grid, c = system.grid, system.contract
    net = load_controller(meta["network"], system)
    ev, bd = NetworkEvaluator(net), network_bounder(net)
    opts = ControlBoundsOptions(max_boxes_per_cell=args.max_boxes, block_side=args.block_side)
    for k in (int(v) for v in args.cells.split(",")):
        m = models[k]
        gamma = clip_to_grid(grid, np.asarray(m["gamma"]))
        touching, _ = grid.cells_touching(gamma)
        todo = np.array(block_order(_blocks_of(grid, touching, args.block_side), grid,
                                    args.block_side))
        t0 = time.process_time()
        boxes = input_boxes(system, todo)
        s_lo, s_hi = sampled_bounds(ev, boxes, opts.samples_per_cell,
                                    np.random.default_rng(opts.seed))
        blocks = make_blocks(np.array([grid.index_of(int(q)) for q in todo]), boxes,
                             opts.block_side)
        lo, hi, b_lo, b_hi, _, n, leaves = tree_bounds(bd, ev, blocks, s_hi, s_lo, opts,
                                                       c.n_latent)
        lines = cell_lines_from_leaves(leaves, blocks, c.n_latent, c.state_scale, todo)
        cpu = time.process_time() - t0
        consts = {int(q): (float(lo[i]), float(hi[i])) for i, q in enumerate(todo)}
        a, b = np.asarray(m["slope"], dtype=float), float(m["intercept"])
        gi = c.input_box(gamma)
        x = gi[:, 0] + np.random.default_rng(1).random((200_000, gi.shape[0])) * (
            gi[:, 1] - gi[:, 0])
        r = ev(x) - x[:, c.n_latent:] @ (a * np.asarray(c.state_scale)) - b
        rows = {"sampled U (stored)": tuple(m["U"]),
                "dense samples": (float(r.min()), float(r.max())),
                "const": residual_bounds_from_cells(system, gamma, a, b, consts),
                "lines": residual_bounds_from_lines(system, gamma, a, b, lines.as_map(),
                                                    consts),
                "pieces": _pieces_u(leaves, c, gamma, a, b, True),
                "pieces, no float32 margin": _pieces_u(leaves, c, gamma, a, b, False)}
        print(json.dumps({"cell": k, "gamma_cells": len(touching), "bounded_cells": len(todo),
                          "boxes": int(n), "cpu_s_per_cell": round(cpu / len(todo), 3),
                          "mean_bound_width": round(float(np.mean(hi - lo)), 3),
                          "mean_sampled_range": round(float(np.mean(b_hi - b_lo)), 3),
                          "mean_leaf_margin": round(float(leaves.margin.mean()), 3),
                          "u_width": {name: round(u[1] - u[0], 3) for name, u in rows.items()}}),
              flush=True)


if __name__ == "__main__":
    main()
