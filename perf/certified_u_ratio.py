"""A certify folder's proven U against its sampled U, and its per-status counts (a store read).

Not part of ``make bench`` (it measures a finished or running ``reach certify`` folder): for
every cell with a ``verified`` U it takes width(proven U) / width(sampled U) and prints the
median, mean, 10th and 90th percentile, beside the counts of ``verified_status`` by proof
method. Reads the store only (safe beside a running certify).

    python -m perf.certified_u_ratio runs/paper-cert
    python -m perf.certified_u_ratio runs/paper-cert --minimax-sample 300

With ``--minimax-sample N`` it also takes N random cells proven by the cell lines and proves U
on each one's own region for the minimax model instead (``minimax_fit_from_bounds``, from the
folder's bounds runs, their per-cell intersection): the same ratio for that model, beside the
stored one of the same cells (what stage 3 would prove with it; its reach step is not redone).
"""
from __future__ import annotations

import argparse
import collections
import json

import numpy as np


def measure(run_dir: str) -> dict:
    """The ratio figures and the (method, status) counts of ``run_dir``."""
    from reach.base.cells import models_by_cell
    from reach.store.run_store import RunStore

    with RunStore.open(run_dir) as st:
        models = models_by_cell(list(st.cells(st.meta().get("options_hash"))))
    counts: collections.Counter = collections.Counter()
    ratios = []
    for m in models.values():
        counts[f"{m.get('verified_method')}/{m.get('verified_status')}"] += 1
        vu, u = m.get("verified_U"), m.get("U")
        if m.get("verified_status") == "verified" and vu and u and u[1] > u[0]:
            ratios.append((vu[1] - vu[0]) / (u[1] - u[0]))
    r = np.asarray(ratios)
    out: dict = {"run": run_dir, "cells": len(models), "counts": dict(counts),
                 "verified_with_ratio": int(r.size)}
    if r.size:
        out.update(median=float(np.median(r)), mean=float(r.mean()),
                   p10=float(np.percentile(r, 10)), p90=float(np.percentile(r, 90)))
    return out


def minimax_ratio(run_dir: str, n: int, seed: int = 0) -> dict:
    """Median / p90 of width(U) / width(sampled U) on ``n`` random cell-lines cells, for the
    stored model and for the minimax model on the same region."""
    import os

    from reach.engine.proofs.bounded_u import minimax_fit_from_bounds, proven_u
    from reach.base.cells import models_by_cell
    from reach.certify.workflow import BOUNDS_DIR, LOOSE_DIR, REFINED_DIR
    from reach.systems.registry import build_system
    from reach.store.run_store import RunStore
    from reach.store.bounds import merge_sound_bounds_and_lines

    with RunStore.open(run_dir) as st:
        meta = st.meta()
        models = models_by_cell(list(st.cells(meta.get("options_hash"))))
    system = build_system(meta["system"], tuple(meta["grid"]))
    runs = [os.path.join(run_dir, d) for d in (BOUNDS_DIR, LOOSE_DIR, REFINED_DIR)
            if os.path.isdir(os.path.join(run_dir, d))]
    bounds, lines, _ = merge_sound_bounds_and_lines(runs, meta, system)
    ks = sorted(k for k, m in models.items() if m.get("verified_status") == "verified"
                and str(m.get("verified_proof")).startswith("cell-lines")
                and m.get("verified_gamma") and m["U"][1] > m["U"][0])
    pick = np.random.default_rng(seed).choice(ks, min(n, len(ks)), replace=False)
    own, mm = [], []
    for k in pick:
        m = models[int(k)]
        gamma = np.asarray(m["verified_gamma"], dtype=float)
        width = m["U"][1] - m["U"][0]
        fit = minimax_fit_from_bounds(system, gamma, bounds, lines)
        u, _ = proven_u(system, gamma, fit[0], fit[1], bounds, lines)
        own.append((m["verified_U"][1] - m["verified_U"][0]) / width)
        mm.append((u[1] - u[0]) / width)
    return {"cells": int(pick.size), "stored_median": float(np.median(own)),
            "stored_p90": float(np.percentile(own, 90)),
            "minimax_median": float(np.median(mm)), "minimax_p90": float(np.percentile(mm, 90))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", help="a reach certify (or reach verify) folder")
    ap.add_argument("--minimax-sample", type=int, default=0, metavar="N",
                    help="also the ratio for the minimax model on N random cell-lines cells")
    a = ap.parse_args()
    out = measure(a.run)
    if a.minimax_sample:
        out["minimax"] = minimax_ratio(a.run, a.minimax_sample)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
