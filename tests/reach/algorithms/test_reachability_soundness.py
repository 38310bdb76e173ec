"""Soundness backbone: dense simulation of the abstract loop never leaves the computed sets.

The abstract loop of a cell is ẋ = f(x, a·x + b + u), u(t) ∈ U any signal. For random cells of
the 128×128 TaxiNet grid with random linear models, trajectories from the corners and random
points of the cell, under constant extreme, bang-bang (one switch and many) and random
piecewise-constant u, are integrated with RK4 (dt = 1 ms, global error far below the 1e-9
tolerance) and every state at time t must lie in the box of each time-interval set covering t,
and the end state in the final box.
"""
from __future__ import annotations

import numpy as np
import pytest

from reach.engine.reach_step.reachability import ReachOptions, ReachResult, reach_step
from reach.base.verdicts import ReachStatus
from reach.systems.linear_controller import LinearControllerModel
from reach.systems.taxinet import TaxiNetPlant, taxinet
from tests.helpers import rk4_held_step, rk4_step

PLANT = TaxiNetPlant()
GRID = taxinet().grid
TOL = 1e-9


def random_model(rng: np.random.Generator, box: np.ndarray) -> LinearControllerModel:
    """Slopes like the paper's cells (deg/m in [-3, 3], deg/deg in [-1, 1]), U width 0.5-8 deg."""
    slope = np.array([rng.uniform(-3, 3), rng.uniform(-1, 1)])
    phi_center = rng.uniform(-25, 25)
    intercept = phi_center - float(slope @ box.mean(axis=1))
    width = rng.uniform(0.5, 8.0)
    lo = -width * rng.uniform(0.2, 0.8)
    return LinearControllerModel(slope, intercept, (lo, lo + width))


def u_signals(rng: np.random.Generator, model: LinearControllerModel, n: int, k: int
              ) -> np.ndarray:
    """(k, n) piecewise-constant inputs: constant extremes, bang-bang, random levels."""
    lo, hi = model.residual_bounds
    u = np.empty((k, n))
    kinds = np.arange(n) % 5
    t = np.arange(k)[:, None]
    for j in range(n):
        if kinds[j] == 0:
            u[:, j] = lo
        elif kinds[j] == 1:
            u[:, j] = hi
        elif kinds[j] == 2:     # one switch at a random time
            s = rng.integers(0, k)
            u[:, j] = np.where(t[:, 0] < s, lo, hi) if rng.random() < 0.5 else \
                np.where(t[:, 0] < s, hi, lo)
        elif kinds[j] == 3:     # bang-bang, random dwell
            flips = rng.random(k) < rng.uniform(0.002, 0.05)
            u[:, j] = np.where(np.cumsum(flips) % 2 == 0, lo, hi)
        else:                   # random levels, piecewise constant
            flips = np.cumsum(rng.random(k) < 0.02)
            u[:, j] = rng.uniform(lo, hi, flips[-1] + 1)[flips]
    return u


def start_points(rng: np.random.Generator, box: np.ndarray, n: int) -> np.ndarray:
    """Corners (each appears with every input kind), then uniform points."""
    corners = np.array([[box[0, i], box[1, j]] for i in (0, 1) for j in (0, 1)])
    pts = rng.uniform(box[:, 0], box[:, 1], (n, 2))
    pts[:20] = np.repeat(corners, 5, axis=0)
    return pts


def check_trajectories(res: ReachResult, model: LinearControllerModel, x0: np.ndarray,
                       u: np.ndarray, dt: float) -> None:
    """RK4 the abstract loop and assert containment at every step."""
    x = x0.copy()
    r = res.step_s
    boxes = res.interval_boxes
    k_all = boxes.shape[0]

    def f(xx: np.ndarray, uu: np.ndarray) -> np.ndarray:
        return PLANT.f(xx, model.control(xx, uu))

    def inside(k: int, xx: np.ndarray, t: float) -> None:
        b = boxes[k]
        ok = np.all((xx >= b[:, 0] - TOL) & (xx <= b[:, 1] + TOL), axis=1)
        assert ok.all(), f"t={t}: state {xx[~ok][0]} outside time-interval box {k}: {b.tolist()}"

    inside(0, x, 0.0)
    for s in range(u.shape[0]):
        if (s + 1) * dt > k_all * r + 1e-12:   # a partial result (region left) ends here
            return
        x = rk4_held_step(f, x, u[s], dt)
        t = (s + 1) * dt
        kf = t / r
        for k in {int(np.floor(kf - 1e-9)), int(np.floor(kf + 1e-9))}:
            if 0 <= k < k_all:
                inside(k, x, t)
    fb = res.final_box
    if not res.ok:   # a region left in the last step: no final set to check
        return
    ok = np.all((x >= fb[:, 0] - TOL) & (x <= fb[:, 1] + TOL), axis=1)
    assert ok.all(), f"end state {x[~ok][0]} outside the final box {fb.tolist()}"


def _run_cells(seed: int, n_cells: int, n_traj: int, horizon: float = 1.0) -> int:
    rng = np.random.default_rng(seed)
    dt = 1e-3
    done = 0
    for cell in rng.choice(GRID.n_cells, n_cells, replace=False):
        box = GRID.box(int(cell))
        model = random_model(rng, box)
        res = reach_step(PLANT, model, box, horizon, ReachOptions())
        if res.status is not ReachStatus.OK:
            continue
        k = int(round(horizon / dt))
        check_trajectories(res, model, start_points(rng, box, n_traj), u_signals(rng, model,
                                                                                 n_traj, k), dt)
        done += 1
    return done


def test_random_cells_simulations_stay_inside():
    assert _run_cells(seed=11, n_cells=8, n_traj=200) >= 6


@pytest.mark.slow
def test_random_cells_simulations_stay_inside_many():
    assert _run_cells(seed=12, n_cells=40, n_traj=300) >= 30


def test_partial_sets_before_leaving_a_region_contain_simulations():
    """LEFT_REGION results: the boxes computed before the exit still hold every trajectory."""
    rng = np.random.default_rng(8)
    seen = 0
    for cell in rng.choice(GRID.n_cells, 12, replace=False):
        box = GRID.box(int(cell))
        model = random_model(rng, box)
        region = box + np.array([[-0.1, 0.1], [-1.0, 1.0]])
        res = reach_step(PLANT, model, box, 1.0, ReachOptions(), region=region)
        if res.status is not ReachStatus.LEFT_REGION:
            continue
        seen += 1
        k = res.first_exit_step
        assert res.interval_boxes.shape[0] == k + 1
        check_trajectories(res, model, start_points(rng, box, 100), u_signals(rng, model, 100, 1000),
                           1e-3)
    assert seen >= 6


@pytest.mark.parametrize("horizon", [0.5, 0.01])
def test_fixed_frequency_style_held_control(horizon):
    """Slope 0, wide U: the fixed-frequency baseline (a held φ ∈ [lo, hi] for T seconds)."""
    rng = np.random.default_rng(3)
    dt = horizon / 500
    for cell in rng.choice(GRID.n_cells, 4, replace=False):
        box = GRID.box(int(cell))
        centre = rng.uniform(-20, 20)
        model = LinearControllerModel.held(2, centre - 15.0, centre + 15.0)
        res = reach_step(PLANT, model, box, horizon, ReachOptions())
        assert res.status is ReachStatus.OK, res.message
        n = 100
        check_trajectories(res, model, start_points(rng, box, n), u_signals(rng, model, n, 500),
                           dt)


def test_paper_like_cells_are_tight_enough():
    """Box-area ratio against simulations stays small (regression guard for tightness)."""
    rng = np.random.default_rng(5)
    box = GRID.box(GRID.flat_of((10, 10)))
    model = LinearControllerModel(np.array([2.195528, 0.716676]), 39.460059, (-0.884287, 0.744294))
    res = reach_step(PLANT, model, box, 1.0, ReachOptions())
    assert res.status is ReachStatus.OK
    n, dt = 400, 1e-3
    x0 = start_points(rng, box, n)
    u = u_signals(rng, model, n, 1000)
    x = x0.copy()
    for s in range(1000):
        x = rk4_step(lambda xx: PLANT.f(xx, model.control(xx, u[s])), x, dt)
    sim = np.ptp(x, axis=0)
    ratio = float(np.prod(res.final_box[:, 1] - res.final_box[:, 0]) / np.prod(sim))
    assert 1.0 <= ratio < 1.5
