"""Whose U is off at the roots of the P1 gap: the sampled one or the proven one (manual).

Not part of ``make bench``: it reads a certified run (``reach certify``), takes the first
``--roots`` certified roots of its P1 gap (:mod:`reach.graph.p1_gap`, most cells unlocked
first) and runs projected gradient ascent / descent (:func:`perf.pgd_range.pgd_range`, 64
restarts per side) on the residual φ − a·s − b over region × latents, twice per root: for the
sampled model over the sampled γ (against the sampled U) and for the proven model over the
proven region (against the proven U). A PGD residual past a U's end is a real point of the
network outside it (that U is unsound there); a U end past the PGD residual bounds how much
looser than the truth it can be. Nothing here is a claim.

    python -m perf.gap_roots_pgd runs/paper-cert --roots 30
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def _model_residual_range(net, system, gamma, slope, intercept) -> tuple[float, float]:
    from perf.pgd_range import pgd_range

    c = system.contract
    box = c.input_box(np.asarray(gamma, dtype=float))
    # a·s = (a * scale)·x_s on the network's state inputs
    lin = np.concatenate([np.zeros(c.n_latent),
                          np.asarray(slope, dtype=float) * np.asarray(c.state_scale)])
    lo, hi = pgd_range(net, box[None], linear=lin[None], steps=80)
    return float(lo[0]) - intercept, float(hi[0]) - intercept


def measure(run_dir: str, n_roots: int) -> dict:
    """The figures for the first ``n_roots`` certified roots of the run's P1 gap."""
    import torch

    from reach.graph.p1_gap import p1_gap, proof_is_usable
    from reach.engine.proofs.bounded_u import clip_to_grid
    from reach.base.cells import models_by_cell
    from reach.systems.registry import build_system
    from reach.systems.inputs import load_controller
    from reach.store.run_store import RunStore
    from reach.graph.stored_graphs import sampled_and_certified_graphs

    torch.set_num_threads(1)
    with RunStore.open(run_dir) as st:
        meta = st.meta()
        models = models_by_cell(st.cells(meta["options_hash"]))
    system = build_system(meta["system"], tuple(meta["grid"]))
    network = meta["network"]
    net = load_controller(network if isinstance(network, str) else network["path"], system)
    sampled, certified = sampled_and_certified_graphs(system.grid.n_cells, models)
    gap = p1_gap(sampled, certified)
    roots = [k for k in gap.roots if proof_is_usable(models[k])][:n_roots]
    rows = []
    for k in roots:
        m = models[k]
        refit = m.get("verified_slope") is not None
        s_lo, s_hi = _model_residual_range(net, system, clip_to_grid(system.grid,
                                                                     np.asarray(m["gamma"])),
                                           m["slope"], float(m["intercept"]))
        p_lo, p_hi = _model_residual_range(
            net, system, m.get("verified_gamma") or m["gamma"],
            m["verified_slope"] if refit else m["slope"],
            float(m["verified_intercept"] if refit else m["intercept"]))
        rows.append({"cell": k, "sampled_U": m["U"], "pgd_sampled_model": [s_lo, s_hi],
                     "proven_U": m["verified_U"], "pgd_proven_model": [p_lo, p_hi]})
    su = np.array([r["sampled_U"] for r in rows])
    sp = np.array([r["pgd_sampled_model"] for r in rows])
    pu = np.array([r["proven_U"] for r in rows])
    pp = np.array([r["pgd_proven_model"] for r in rows])
    return {"run": run_dir, "roots": len(rows), "roots_in_gap": len(gap.roots),
            "sampled_U_broken_high_median": float(np.median(sp[:, 1] - su[:, 1])),
            "sampled_U_broken_low_median": float(np.median(su[:, 0] - sp[:, 0])),
            "sampled_U_broken_cells": int(np.sum((sp[:, 1] > su[:, 1]) | (sp[:, 0] < su[:, 0]))),
            "proven_U_slack_high_median": float(np.median(pu[:, 1] - pp[:, 1])),
            "proven_U_slack_low_median": float(np.median(pp[:, 0] - pu[:, 0])),
            "proven_U_below_pgd": int(np.sum((pp[:, 1] > pu[:, 1] + 1e-9)
                                             | (pp[:, 0] < pu[:, 0] - 1e-9))),
            "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a `reach certify` folder")
    ap.add_argument("--roots", type=int, default=30, help="roots measured (default 30)")
    ap.add_argument("--json", action="store_true", help="print every root's figures too")
    args = ap.parse_args()
    out = measure(args.run, args.roots)
    if not args.json:
        out.pop("rows")
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
