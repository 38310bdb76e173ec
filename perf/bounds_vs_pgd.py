"""How much wider than the truth a stored run's sound cell bounds are (manual measurement).

Not part of ``make bench``: it reads a finished sound-bounds run (``reach run --hz F`` or the
``bounds-1hz`` folder of ``reach certify``), draws ``--cells`` of its cells at random (fixed
seed), and compares each cell's sound interval [φ_lo, φ_hi] with the largest range projected
gradient ascent / descent finds over cell × latents (:func:`perf.pgd_range.pgd_range`, 64
restarts per side) and the run's own sampled values. No sound interval can be narrower than a
range the network is seen to take, so ``width - seen range`` is an upper bound of the
looseness; a negative value would be an unsoundness and is counted (``narrower_than_seen``).

    python -m perf.bounds_vs_pgd runs/cert/bounds-1hz --cells 512
    python -m perf.bounds_vs_pgd runs/cert/bounds-1hz --also runs/cert/bounds-loose  # certify's
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def measure(bounds_run: str, n_cells: int, seed: int = 0, also: list[str] | None = None) -> dict:
    """The figures for ``n_cells`` random cells of ``bounds_run`` (all if fewer are stored);
    with ``also`` (more bounds runs of the same network and grid), of the per-cell intersection
    of all of them, as ``reach certify`` uses them (each is sound on its own)."""
    import torch

    from perf.pgd_range import pgd_range
    from reach.engine.bounds.control_bounds import input_boxes
    from reach.base.cells import models_by_cell
    from reach.systems.registry import build_system
    from reach.systems.inputs import load_controller
    from reach.store.run_store import RunStore

    torch.set_num_threads(1)
    with RunStore.open(bounds_run) as st:
        meta = st.meta()
        models = models_by_cell(list(st.cells(meta.get("options_hash"))))
    system = build_system(meta["system"], tuple(meta["grid"]))
    network = meta["network"]
    net = load_controller(network if isinstance(network, str) else network["path"], system)
    ks = np.array(sorted(k for k, m in models.items() if m.get("control_bounds") is not None))
    rng = np.random.default_rng(seed)
    pick = np.sort(rng.choice(ks, min(n_cells, ks.size), replace=False))
    lo = np.array([models[int(k)]["control_bounds"][0] for k in pick])
    hi = np.array([models[int(k)]["control_bounds"][1] for k in pick])
    for other in also or []:
        with RunStore.open(other) as st:
            more = models_by_cell(list(st.cells(st.meta().get("options_hash"))))
        for i, k in enumerate(pick):
            cb = more.get(int(k), {}).get("control_bounds")
            if cb is not None:
                lo[i], hi[i] = max(lo[i], cb[0]), min(hi[i], cb[1])
    p_lo, p_hi = pgd_range(net, input_boxes(system, pick))
    sampled = np.array([models[int(k)].get("control_bounds_sampled", [np.inf, -np.inf])
                        for k in pick], dtype=float)
    s_lo, s_hi = sampled[:, 0], sampled[:, 1]
    seen = np.maximum(p_hi, s_hi) - np.minimum(p_lo, s_lo)
    width = hi - lo
    gap = width - seen
    return {"bounds_run": bounds_run, "also": list(also or []), "cells": int(pick.size),
            "seed": seed,
            "mean_width": float(width.mean()), "mean_seen_range": float(seen.mean()),
            "mean_gap": float(gap.mean()), "median_gap": float(np.median(gap)),
            "p90_gap": float(np.percentile(gap, 90)), "max_gap": float(gap.max()),
            "narrower_than_seen": int(np.sum((lo > np.minimum(p_lo, s_lo) + 1e-9)
                                             | (hi < np.maximum(p_hi, s_hi) - 1e-9)))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bounds_run", help="a sound-bounds run folder")
    ap.add_argument("--cells", type=int, default=512, help="random cells to measure (512)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--also", action="append", default=[], metavar="BOUNDS_RUN",
                    help="another bounds run: measure the per-cell intersection (repeatable)")
    a = ap.parse_args()
    print(json.dumps(measure(a.bounds_run, a.cells, a.seed, a.also)))


if __name__ == "__main__":
    main()
