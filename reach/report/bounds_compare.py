"""`reach bounds-compare A B`: two runs' control bounds on the cells both hold.

For deciding between control-bound options (a budget, ``--cb-stuck-splits``): per run the mean
and median interval width, the share of cells that met the tolerance and the mean seconds per
cell (the run's own per-cell figure, bounds + one period), and per cell which run is tighter.
Two *sound* runs must overlap on every cell (each interval holds every network value of the
cell); a cell where they are disjoint means one of them is unsound, and is reported (the command
then exits 1), so the comparison is also a cross-check of two independent computations.
"""
from __future__ import annotations

import numpy as np

from reach.base.cells import cell_name, cell_number
from checker.errors import InputError
from reach.store.run_store import RunStore

__all__ = ["compare_bounds"]


def _load(run: str) -> tuple[dict, dict[int, tuple[list, bool, float]]]:
    """(meta, cell -> (bounds, converged, seconds)) of a run's cells with control bounds."""
    with RunStore.open(run, read_only=True) as st:
        meta = st.meta()
        digest = meta.get("options_hash")
        pairs = list(zip(st.cells(digest), st.all_stats(digest)))   # both in cell-id order
    out = {}
    for m, stats in pairs:
        if m.get("control_bounds") is None:
            continue
        out[cell_number(m["id"])] = (m["control_bounds"],
                                           bool(m.get("control_bounds_converged", False)),
                                           float(stats.get("seconds", float("nan"))))
    return meta, out


def compare_bounds(run_a: str, run_b: str) -> dict:
    """The comparison as a JSON-ready dict (see the module docstring)."""
    meta_a, a = _load(run_a)
    meta_b, b = _load(run_b)
    for key in ("system", "grid", "network_sha256"):
        if meta_a.get(key) != meta_b.get(key):
            raise InputError(f"the runs differ in {key}: {meta_a.get(key)} / {meta_b.get(key)}",
                             file=run_b, fix="compare runs of the same network and grid")
    common = sorted(set(a) & set(b))
    if not common:
        raise InputError("the runs have no cell with control bounds in common", file=run_b,
                         fix="give two `reach run --hz F` runs over overlapping cells")
    ba = np.array([a[k][0] for k in common], dtype=float)
    bb = np.array([b[k][0] for k in common], dtype=float)
    wa, wb = ba[:, 1] - ba[:, 0], bb[:, 1] - bb[:, 0]
    disjoint = [k for k, x, y in zip(common, ba, bb) if x[0] > y[1] or y[0] > x[1]]

    def side(run: str, meta: dict, d: dict, w: np.ndarray) -> dict:
        sec = np.array([d[k][2] for k in common])
        return {"run": run, "mode": meta.get("control_bounds_mode"),
                "control_bounds_options": meta.get("options", {}).get("control_bounds"),
                "mean_width_deg": float(w.mean()), "median_width_deg": float(np.median(w)),
                "converged_fraction": float(np.mean([d[k][1] for k in common])),
                "mean_seconds_per_cell": float(np.nanmean(sec)) if np.isfinite(sec).any()
                else None}

    return {"cells": len(common), "a": side(run_a, meta_a, a, wa), "b": side(run_b, meta_b, b, wb),
            "a_tighter": int(np.sum(wa < wb - 1e-9)), "b_tighter": int(np.sum(wb < wa - 1e-9)),
            "disjoint": len(disjoint), "disjoint_cells": [cell_name(k) for k in disjoint[:20]],
            "both_sound": meta_a.get("control_bounds_mode") == "sound"
            and meta_b.get("control_bounds_mode") == "sound"}
