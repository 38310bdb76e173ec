"""End-to-end soundness of the pipeline's per-cell result.

For random cells, the *abstract* loop ẋ = f(x, a·x + b + u) with u(t) ∈ U -- constant at either
end, bang-bang with random switching times, and random time-varying values -- is simulated densely
from many points of the cell with its own RK4 (not the code under test). Every state must lie in
the time-interval box of its time step and in γ, every end state in the final box and in a
reported successor cell, or outside the grid with ``leaves_grid`` set.
"""
from __future__ import annotations

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from reach.engine.cell_step import CellStatus, process_cells
from reach.engine.abstraction.network_eval import NetworkEvaluator
from reach.engine.reach_step.reachability import ReachOptions
from reach.base.options import PipelineOptions
from reach.systems import taxinet
from tests.helpers import rk4_held_step

TOL = 1e-9
SUB = 4          # RK4 substeps per reach step


def _u_signals(lo: float, hi: float, n: int, n_t: int, rng: np.random.Generator) -> np.ndarray:
    """(n_t, 4n) inputs: low, high, bang-bang with one random switch, uniform random each substep."""
    t = np.arange(n_t)[:, None]
    switch = rng.integers(0, n_t, size=n)[None, :]
    first = np.where(rng.random(n) < 0.5, lo, hi)[None, :]
    bang = np.where(t < switch, first, lo + hi - first)
    rand = rng.uniform(lo, hi, size=(n_t, n))
    return np.concatenate([np.full((n_t, n), lo), np.full((n_t, n), hi), bang, rand], axis=1)


def _dense_check(system, result, rng: np.random.Generator, n_starts: int = 150) -> None:
    """Simulate the abstract loop of one cell and assert every containment."""
    grid, plant, fit, res = system.grid, system.plant, result.fit, result.reach
    k_steps, r = res.interval_boxes.shape[0], res.step_s
    assert res.n_steps == k_steps
    box = result.box
    corners = np.array([[box[0, a], box[1, b]] for a in (0, 1) for b in (0, 1)])
    starts = np.concatenate([corners, rng.uniform(box[:, 0], box[:, 1], (n_starts - 4, 2))])
    lo, hi = fit.residual_bounds
    n_t = k_steps * SUB
    u = _u_signals(lo, hi, n_starts, n_t, rng)
    x = np.tile(starts, (4, 1))
    h = r / SUB
    gamma = fit.gamma

    def rhs(y, uu):
        return plant.f(y, y @ fit.slope + fit.intercept + uu)

    def check(y, k):
        b = res.interval_boxes[k]
        assert np.all(y >= b[:, 0] - TOL) and np.all(y <= b[:, 1] + TOL), \
            f"cell_{result.k}: a trajectory leaves time-interval box {k}"
        assert np.all(y >= gamma[:, 0] - TOL) and np.all(y <= gamma[:, 1] + TOL), \
            f"cell_{result.k}: a trajectory leaves gamma at step {k}"

    check(x, 0)
    for j in range(n_t):
        x = rk4_held_step(rhs, x, u[j], h)
        check(x, j // SUB)                       # time (j+1)h lies in step j // SUB
    fb = res.final_box
    assert np.all(x >= fb[:, 0] - TOL) and np.all(x <= fb[:, 1] + TOL), "end state outside final box"
    succ = set(result.successors)
    for y in x:
        inside = np.all(y >= grid.low) and np.all(y <= grid.high)
        if not inside:
            assert result.leaves_grid, f"cell_{result.k}: leaves the grid but not flagged"
            continue
        owners = {grid.flat_of(tuple(int(v) for v in np.minimum(
            np.floor((y - np.array(grid.low)) / grid.widths), np.array(grid.shape) - 1)))}
        assert owners & succ, f"cell_{result.k}: end state {y} in no reported successor"


def _run_cells(system, network, cells, options):
    results = process_cells(system, network, cells, options, ReachOptions())
    ok = [r for r in results if r.status == CellStatus.OK]
    for r in results:
        if r.status != CellStatus.OK:
            assert not r.successors
    return results, ok


@pytest.mark.shared
def test_random_cells_of_the_paper_network(paper_onnx):
    system = taxinet()
    net = NetworkEvaluator(load_network(str(paper_onnx)))
    rng = np.random.default_rng(2024)
    idx = rng.integers(16, 112, size=(6, 2))
    cells = sorted({system.grid.flat_of((int(i), int(j))) for i, j in idx})
    results, ok = _run_cells(system, net, cells, PipelineOptions())
    assert len(ok) >= 3, [(r.k, r.status) for r in results]
    for r in ok:
        _dense_check(system, r, rng)


def test_cells_of_a_small_network(tiny_onnx):
    system = taxinet((16, 16))
    net = NetworkEvaluator(load_network(str(tiny_onnx)))
    rng = np.random.default_rng(7)
    cells = sorted(rng.choice(256, 5, replace=False).tolist())
    results, ok = _run_cells(system, net, cells,
                             PipelineOptions(n_sims=40, n_regression=500))
    assert ok
    for r in ok:
        _dense_check(system, r, rng, n_starts=60)


def test_the_check_can_fail(tiny_onnx):
    """Simulating with a U wider than the sets were computed for must fail: not vacuous."""
    system = taxinet((16, 16))
    net = NetworkEvaluator(load_network(str(tiny_onnx)))
    (r,) = process_cells(system, net, [136], PipelineOptions(n_sims=40, n_regression=500),
                         ReachOptions())
    assert r.status == CellStatus.OK
    lo, hi = r.fit.residual_bounds
    from dataclasses import replace
    r.fit = replace(r.fit, residual_bounds=(lo - 5.0, hi + 5.0))
    with pytest.raises(AssertionError):
        _dense_check(system, r, np.random.default_rng(0), n_starts=40)


@pytest.mark.shared
def test_escape_growth_cells_are_sound(paper_onnx):
    """γ grown towards the escaping states: the same dense check holds on cells that retried.

    cell_18_95 (p ≈ -7.1 m, θ ≈ 14.8°) never fits under the paper's uniform rule (its U grows
    with γ faster than γ does); under ``escape`` it fits after one retry.
    """
    from reach.base.options import GammaGrowth

    system = taxinet()
    net = NetworkEvaluator(load_network(str(paper_onnx)))
    rng = np.random.default_rng(11)
    cells = [system.grid.flat_of((18, 95)), system.grid.flat_of((62, 64)),
             system.grid.flat_of((10, 80))]
    results, ok = _run_cells(system, net, cells, PipelineOptions(gamma_growth=GammaGrowth.ESCAPE))
    assert len(ok) == 3 and max(r.retries for r in ok) >= 1, [(r.k, r.status) for r in results]
    for r in ok:
        assert np.all(r.fit.gamma[:, 0] <= r.box[:, 0]) and np.all(r.fit.gamma[:, 1] >= r.box[:, 1])
        _dense_check(system, r, rng)


def test_grow_towards_contains_gamma_and_the_escape():
    from reach.engine.cell_step import grow_towards

    gamma = np.array([[0.0, 1.0], [0.0, 1.0]])
    escaped = np.array([[0.2, 0.8], [-1.0, 1.0]])      # left γ below in the second state only
    g = grow_towards(gamma, escaped, 0.25)
    assert np.array_equal(g[0], gamma[0])              # a side nothing crossed does not move
    assert g[1, 0] == pytest.approx(-1.5) and g[1, 1] == pytest.approx(1.5)
