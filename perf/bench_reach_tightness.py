"""Tightness and speed of the one-step reach engine (``reach_step``).

Per cell: ratio = area(final box) / area(box of 10,000 simulated end states) of the abstract loop
ẋ = f(x, a·x + b + u), u ∈ U (aim ≤ 1.5), and the time of one ``reach_step`` call (1 s, 100
steps, paper options). Cells: the 10 cells of ``../shared/taxinet/paper_cells.json`` with the
paper's own models (when present), and 50 random cells of the 128×128 grid with random models
(slopes in the paper's ranges, U widths 0.5-8 deg); and ``reach_step_batch`` on 256 cells. Simulations: RK4 with dt = 5 ms from the
corners and uniform points, 1/5 each constant u = u_lo, u = u_hi, one switch, bang-bang with
random dwell, random piecewise-constant levels. A simulated end state outside the final box
would be a soundness bug: the bench raises instead of reporting.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from reach.engine.reach_step.reachability import ReachOptions, reach_step, reach_step_batch
from reach.base.verdicts import ReachStatus
from reach.base.cells import cell_name
from reach.systems.linear_controller import LinearControllerModel
from reach.systems.taxinet import TaxiNetPlant, taxinet

PAPER_CELLS = Path(__file__).resolve().parents[1].parent / "shared" / "taxinet" / "paper_cells.json"
N_SIMS = 10_000
DT = 0.005


def _inputs(rng: np.random.Generator, lo: float, hi: float, n: int, k: int) -> np.ndarray:
    """(k, n) piecewise-constant input signals of five kinds."""
    kind = np.arange(n) % 5
    steps = np.arange(k)[:, None]
    u = np.empty((k, n))
    u[:, kind == 0] = lo
    u[:, kind == 1] = hi
    sw = rng.integers(0, k, n)
    first = rng.random(n) < 0.5
    one = np.where((steps < sw) == first, lo, hi)
    flips = np.cumsum(rng.random((k, n)) < rng.uniform(0.01, 0.2, n), axis=0)
    bang = np.where(flips % 2 == 0, lo, hi)
    lev_idx = np.cumsum(rng.random((k, n)) < 0.1, axis=0)
    levels = rng.uniform(lo, hi, (k + 1, n))
    lev = np.take_along_axis(levels, lev_idx, axis=0)
    for j, src in ((2, one), (3, bang), (4, lev)):
        u[:, kind == j] = src[:, kind == j]
    return u


def _simulate(plant: TaxiNetPlant, model: LinearControllerModel, box: np.ndarray,
              rng: np.random.Generator) -> np.ndarray:
    """End states of N_SIMS abstract-loop trajectories over 1 s."""
    x = rng.uniform(box[:, 0], box[:, 1], (N_SIMS, 2))
    corners = np.array([[box[0, i], box[1, j]] for i in (0, 1) for j in (0, 1)])
    x[:40] = np.repeat(corners, 10, axis=0)
    k = int(round(1.0 / DT))
    u = _inputs(rng, *model.residual_bounds, N_SIMS, k)
    for s in range(k):
        def f(xx: np.ndarray) -> np.ndarray:
            return plant.f(xx, model.control(xx, u[s]))
        k1 = f(x)
        k2 = f(x + 0.5 * DT * k1)
        k3 = f(x + 0.5 * DT * k2)
        x = x + DT / 6.0 * (k1 + 2 * k2 + 2 * k3 + f(x + DT * k3))
    return x


def _cell(plant: TaxiNetPlant, model: LinearControllerModel, box: np.ndarray,
          rng: np.random.Generator, opts: ReachOptions) -> dict:
    """Ratio, time and status of one cell."""
    reach_step(plant, model, box, 1.0, opts)  # warm
    reps = 5
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(reps):
        res = reach_step(plant, model, box, 1.0, opts)
    wall = (time.perf_counter() - t0) / reps * 1e3
    cpu = (time.process_time() - c0) / reps * 1e3
    out = {"status": res.status.value, "wall_ms": wall, "cpu_ms": cpu,
           "iters_per_step": res.error_iterations / max(1, res.interval_boxes.shape[0])}
    if res.status is not ReachStatus.OK:
        return out
    end = _simulate(plant, model, box, rng)
    fb = res.final_box
    if not np.all((end >= fb[:, 0]) & (end <= fb[:, 1])):
        raise AssertionError(f"simulated end state outside the final box {fb.tolist()}")
    out["ratio"] = float(np.prod(fb[:, 1] - fb[:, 0]) / np.prod(np.ptp(end, axis=0)))
    out["ratio_p"], out["ratio_theta"] = (float(v) for v in (fb[:, 1] - fb[:, 0]) /
                                          np.ptp(end, axis=0))
    return out


def _cases(rng: np.random.Generator) -> list[tuple[str, str, LinearControllerModel, np.ndarray]]:
    """(group, label, model, box): paper cells, then random cells."""
    grid = taxinet().grid
    cases = []
    if PAPER_CELLS.exists():
        for key, c in json.loads(PAPER_CELLS.read_text()).items():
            k = grid.flat_of((c["p_index"], c["theta_index"]))
            m = LinearControllerModel(np.array(c["slope_deg_per_m_and_deg_per_deg"]),
                                      c["intercept_deg"], tuple(c["U_deg"]))
            cases.append(("paper", f"{cell_name(k)} ({key})", m, grid.box(k)))
    for k in rng.choice(grid.n_cells, 50, replace=False):
        box = grid.box(int(k))
        slope = np.array([rng.uniform(-3, 3), rng.uniform(-1, 1)])
        width = rng.uniform(0.5, 8.0)
        lo = -width * rng.uniform(0.2, 0.8)
        m = LinearControllerModel(slope, rng.uniform(-25, 25) - float(slope @ box.mean(axis=1)),
                                  (lo, lo + width))
        cases.append(("random", cell_name(k), m, box))
    return cases


def _batch_timing(plant: TaxiNetPlant, opts: ReachOptions, rng: np.random.Generator,
                  n_cells: int) -> tuple[float, float, float]:
    """(CPU ms per cell batched, CPU ms per cell one at a time, max |difference|) on n_cells."""
    cases = [c for c in _cases(rng) if c[0] == "random"]
    while len(cases) < n_cells:
        cases += [c for c in _cases(rng) if c[0] == "random"]
    cases = cases[:n_cells]
    models, boxes = [c[2] for c in cases], [c[3] for c in cases]
    t0 = time.process_time()
    batch = reach_step_batch(plant, models, boxes, 1.0, opts)
    t_batch = (time.process_time() - t0) / n_cells * 1e3
    t0 = time.process_time()
    single = [reach_step(plant, m, b, 1.0, opts) for m, b in zip(models, boxes)]
    t_single = (time.process_time() - t0) / n_cells * 1e3
    diff = max((float(np.max(np.abs(a.final_box - b.final_box))) for a, b in zip(single, batch)
                if a.ok and b.ok), default=0.0)
    return t_batch, t_single, diff


def run() -> str:
    """Markdown section: per-group medians, batched timing, then the paper cells one by one."""
    rng = np.random.default_rng(2024)
    plant, opts = TaxiNetPlant(), ReachOptions()
    rows = [(g, label, _cell(plant, m, box, rng, opts)) for g, label, m, box in _cases(rng)]
    timing = _batch_timing(plant, opts, np.random.default_rng(7), 256)
    lines = ["## Reach engine: tightness and speed (`reach_step`, 1 s, paper options)", "",
             "Ratio = area(final box) / area(box of 10,000 simulated end states of the abstract "
             "loop; constant, one-switch, bang-bang and random piecewise-constant u). Times: one "
             "`reach_step` call (100 steps of 0.01 s), mean of 5; the machine is shared, so wall "
             "times are noisy (CPU time is the steadier figure).", "",
             "| cells | n | OK | median ratio | p90 ratio | max ratio | median CPU ms | "
             "median wall ms | error iterations / step |", "|---|---|---|---|---|---|---|---|---|"]
    for g in ("paper", "random"):
        sel = [r for gg, _, r in rows if gg == g]
        if not sel:
            continue
        ok = [r for r in sel if "ratio" in r]
        ratios = np.array([r["ratio"] for r in ok]) if ok else np.array([np.nan])
        lines.append(f"| {g} | {len(sel)} | {len(ok)} | {np.median(ratios):.3f} | "
                     f"{np.percentile(ratios, 90):.3f} | {ratios.max():.3f} | "
                     f"{np.median([r['cpu_ms'] for r in sel]):.1f} | "
                     f"{np.median([r['wall_ms'] for r in sel]):.1f} | "
                     f"{np.median([r['iters_per_step'] for r in sel]):.2f} |")
    lines += ["", f"Batched (`reach_step_batch`, 256 random cells in one call): "
              f"{timing[0]:.2f} ms CPU per cell, against {timing[1]:.1f} ms per cell one at a "
              f"time on the same cells; largest final-box difference {timing[2]:.1e}.", ""]
    lines += ["| paper cell | status | ratio (p, θ widths) | CPU ms |", "|---|---|---|---|"]
    for g, label, r in rows:
        if g == "paper":
            rat = (f"{r['ratio']:.3f} ({r['ratio_p']:.3f}, {r['ratio_theta']:.3f})"
                   if "ratio" in r else "-")
            lines.append(f"| {label} | {r['status']} | {rat} | {r['cpu_ms']:.1f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
