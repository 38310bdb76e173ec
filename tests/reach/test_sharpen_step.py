"""More proofs of a cell's step from the same bounds (``reach.engine.proofs.sharpen_step``) and the
minimax model (``bounded_u.minimax_fit_from_bounds``).

The tiny ReLU controller of ``test_verify_pass`` on two cells of the 128 x 128 grid (the sound
bounds and lines of ``test_bounded_u``). The minimax model's U from the bounds must be no wider
than any other model's (an LP optimum: least squares, the sampled fit and perturbed slopes all
lose) and must hold on dense samples of the network; the sharpened successors must hold the end
states of the *network* loop from the cell (fresh and adversarial latents), and dropping the
successor most end states reach must be caught by that same check.
"""
from __future__ import annotations

import numpy as np
import pytest

from reach.engine.proofs.bounded_u import (minimax_fit_from_bounds, proven_u, refit_from_bounds,
                                        residual_bounds_from_lines)
from reach.engine.reach_step.reachability import ReachOptions
from reach.engine.proofs.sharpen_step import SharpenOptions, sharpen_cell, split_box
from checker.errors import InputError
from tests.reach.test_bounded_u import cell_bounds, cell_lines, sound_bounds  # noqa: F401
from tests.reach.test_verify_pass import (_residual_extremes, _rk4, _setup,  # noqa: F401
                                          small_run, small_run_base)


def _width(u) -> float:
    return u[1] - u[0]


def test_split_box_covers_the_box_with_shared_faces():
    box = np.array([[-0.3, 0.1], [7.03125, 7.5]])
    parts = split_box(box, 3)
    assert len(parts) == 9
    lows = sorted({float(p[0, 0]) for p in parts}) + [0.1]
    highs = [-0.3] + sorted({float(p[0, 1]) for p in parts})
    assert lows == highs                                     # faces are the same floats
    rng = np.random.default_rng(0)
    pts = box[:, 0] + rng.random((2000, 2)) * (box[:, 1] - box[:, 0])
    pts = np.concatenate([pts, box.T, [[box[0, 0], box[1, 1]], [box[0, 1], box[1, 0]]]])
    inside = [any(np.all((p >= q[:, 0]) & (p <= q[:, 1])) for q in parts) for p in pts]
    assert all(inside)
    assert len(split_box(box, 1)) == 1 and np.array_equal(split_box(box, 1)[0], box)


@pytest.mark.parametrize("with_lines", [True, False])
def test_minimax_model_has_the_narrowest_u_and_it_holds_on_the_network(small_run, cell_bounds,
                                                                       cell_lines, with_lines):
    """With the lines the LP's U is the lines-only U; with the constant bounds alone it is the
    constant-bounds U (``proven_u`` without lines)."""
    system, net, models = _setup(small_run)
    rng = np.random.default_rng(0)
    lines = cell_lines if with_lines else None

    def u_of(gamma, slope, icpt):
        if with_lines:
            return residual_bounds_from_lines(system, gamma, np.asarray(slope), icpt, lines)
        return proven_u(system, gamma, np.asarray(slope), icpt, cell_bounds, None)[0]

    for m in models.values():
        gamma = np.asarray(m["gamma"])
        a, b = minimax_fit_from_bounds(system, gamma, cell_bounds, lines)
        best = u_of(gamma, a, b)
        assert abs(best[0] + best[1]) < 1e-6 * max(1.0, _width(best))    # centred on 0
        ls = refit_from_bounds(system, gamma, cell_bounds, lines)
        rivals = [(np.asarray(m["slope"]), m["intercept"]), ls]
        rivals += [(a + rng.normal(scale=0.05, size=a.shape), b) for _ in range(40)]
        for slope, icpt in rivals:
            u = u_of(gamma, slope, icpt)
            assert _width(best) <= _width(u) + 1e-9, (slope, u, best)
        lo, hi = _residual_extremes(system, net, {**m, "slope": list(a), "intercept": b}, rng)
        assert best[0] <= lo and hi <= best[1]


def test_minimax_claims_nothing_without_bounds(small_run, cell_bounds):
    system, _, models = _setup(small_run)
    gamma = np.asarray(next(iter(models.values()))["gamma"])
    assert minimax_fit_from_bounds(system, gamma, {}, None) is None
    off = gamma + np.array([[0.0, 0.0], [0.0, 40.0]])            # θ beyond 30 deg
    assert minimax_fit_from_bounds(system, off, cell_bounds, None) is None


def _end_states(system, net, box: np.ndarray, rng, n: int = 200, steps: int = 100):
    """End states of the network loop over one step from random starts and the corners of
    ``box``: fresh latents for a third of the runs, the corner pushing φ up or down for the rest."""
    c = system.contract
    corners = np.array([[u, v] for u in (-0.8, 0.8) for v in (-0.8, 0.8)])
    x = box[:, 0] + rng.random((n, 2)) * (box[:, 1] - box[:, 0])
    x[:4] = np.array([[box[0, i], box[1, j]] for i in (0, 1) for j in (0, 1)])
    mode = np.arange(n) % 3

    def control(s: np.ndarray) -> np.ndarray:
        vals = np.stack([net.evaluate(c.network_input(s, np.repeat(z[None], len(s), 0)))[:, 0]
                         for z in corners], axis=1)
        fresh = net.evaluate(c.network_input(s, rng.uniform(-0.8, 0.8, (len(s), 2))))[:, 0]
        return np.where(mode == 0, fresh, np.where(mode == 1, vals.max(1), vals.min(1)))

    dt = system.step_s / steps
    for _ in range(steps):
        x = _rk4(system.plant.f, x, control, dt)
    return x


def _cells_holding(system, x: np.ndarray) -> list[set[int]]:
    grid = system.grid
    return [set(grid.cells_touching(np.stack([p, p], axis=1))[0]) for p in x]


@pytest.mark.parametrize("split", [1, 2])
def test_sharpened_successors_hold_the_network_loop_and_a_dropped_cell_is_caught(
        small_run, cell_bounds, cell_lines, split):
    system, net, models = _setup(small_run)
    rng = np.random.default_rng(4)
    caught = 0
    for m in models.values():
        r = sharpen_cell(system, np.asarray(m["box"]), m["gamma"], m["slope"], m["intercept"],
                         cell_bounds, cell_lines, ReachOptions(), SharpenOptions(split=split))
        assert r is not None and r.parts == split ** 2 and r.proofs >= r.parts
        holding = _cells_holding(system, _end_states(system, net, np.asarray(m["box"]), rng))
        succ = set(r.successors)
        assert all(h & succ for h in holding), m["id"]
        # planted bug: the successor most end states lie in, dropped (and only it)
        counts = {k: sum(k in h for h in holding) for k in succ}
        top = max(counts, key=counts.get)
        caught += not all(h & (succ - {top}) for h in holding)
    assert caught >= 1


def test_sharpen_options_refuse_bad_values():
    with pytest.raises(InputError, match="split") as err:
        SharpenOptions(split=0)
    assert "--sharpen-split" in str(err.value)
    with pytest.raises(InputError, match="margin"):
        SharpenOptions(margin=float("nan"))
