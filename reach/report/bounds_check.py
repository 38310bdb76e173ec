"""Cross-check of a run's stored control bounds: `reach bounds-check RUN --points N`.

Draws N random points (a random stored cell, a uniform state in it, uniform latents), runs the
network (float32, as in inference) and counts values outside the cell's ``control_bounds``.
Sound bounds (``control_bounds_mode`` = sound) must give zero; sampled ones (the paper's) may
not, and the count says how unsound they are. Also reports the mean width of the bounds.
"""
from __future__ import annotations

import numpy as np

from reach.engine.bounds.control_bounds import ControlBounds, cross_check
from reach.base.cells import cell_number
from checker.errors import InputError
from reach.report.run_views import load_run

__all__ = ["check_run"]


def check_run(run_dir: str, n_points: int, seed: int = 1, network: str | None = None) -> dict:
    """Sample ``n_points`` points of the run's cells; violations, worst excess, mean width."""
    from reach.report.plots import _network

    if n_points < 1:
        raise InputError(f"--points must be >= 1, got {n_points}", where="--points",
                         fix="e.g. --points 100000")
    run = load_run(run_dir)
    rows = [(cell_number(m["id"]), m["control_bounds"]) for m in run.models
            if m.get("control_bounds") is not None]
    if not rows:
        raise InputError("no cell of this run has control bounds", file=run.path,
                         fix="use a run made with `reach run --hz F`")
    cells = np.array([k for k, _ in rows])
    lo = np.array([b[0] for _, b in rows], dtype=float)
    hi = np.array([b[1] for _, b in rows], dtype=float)
    mode = run.meta.get("control_bounds_mode", "unknown")
    bounds = ControlBounds(cells, lo, hi, lo, hi, np.ones(cells.size, bool), mode == "sound", 0)
    res = cross_check(run.system, _network(run, network), bounds, n_points, seed)
    return {"run": run.path, "mode": mode, "cells": int(cells.size), "points": res.points,
            "violations": res.violations, "worst_excess_deg": res.worst_excess_deg,
            "mean_width_deg": res.mean_width_deg}
