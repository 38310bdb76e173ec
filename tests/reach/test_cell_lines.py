"""Sound per-cell lines in the state (``cell_lines``) and the U over γ made from them.

Tries to break them: 10^5 points of cell × latents must lie between each cell's two lines
(random ReLU chain, the default network, the paper's); the U over a γ of several cells from
the lines must contain the residuals of 10^5 samples of γ × latents and never be wider than
the U from the constant bounds; on a controller whose sound U is tight (exactly linear in the
state) the same residual check fails for the U shrunk by 1 %, so the check has teeth.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from reach.engine.proofs.bounded_u import (residual_bounds_from_cells, residual_bounds_from_lines)
from reach.engine.bounds.block_bab import block_order
from reach.engine.bounds.cell_lines import line_pair, lines_from_store
from reach.base.options import ControlBoundsOptions
from reach.engine.bounds.control_bounds import compute_control_bounds, network_bounder
from reach.engine.abstraction.network_eval import NetworkEvaluator
from reach.systems.taxinet import taxinet

ROOT = Path(__file__).resolve().parents[2]
DEFAULT_NET = ROOT / "reach" / "default_net" / "taxinet_default.onnx"
PAPER_NET = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"


def _bounds(system, net, cells, boxes=60):
    """Sound bounds (with lines) of ``cells`` in block order, small budget."""
    cells = np.array(block_order(list(cells), system.grid, 2))
    return compute_control_bounds(system, NetworkEvaluator(net), cells,
                                  ControlBoundsOptions(max_boxes_per_cell=boxes),
                                  network_bounder(net))


def _points(system, cells, n, rng):
    """n states spread over the cells (uniform per cell), their cell index, latents."""
    grid, c = system.grid, system.contract
    pick = rng.integers(0, len(cells), n)
    boxes = np.stack([grid.box(int(k)) for k in cells])[pick]
    s = boxes[:, :, 0] + rng.random(boxes.shape[:2]) * (boxes[:, :, 1] - boxes[:, :, 0])
    z = np.array(c.latent_low) + rng.random((n, c.n_latent)) * (
        np.array(c.latent_high) - np.array(c.latent_low))
    return s, pick, z


def _line_slack(system, net, b, n=100_000, seed=0):
    """(φ − lower(s), upper(s) − φ) at n random points of the cells × latents."""
    s, pick, z = _points(system, b.cells, n, np.random.default_rng(seed))
    phi = NetworkEvaluator(net)(system.contract.network_input(s, z))
    lower = np.sum(b.lines.lower[pick, :-1] * s, axis=1) + b.lines.lower[pick, -1]
    upper = np.sum(b.lines.upper[pick, :-1] * s, axis=1) + b.lines.upper[pick, -1]
    return phi - lower, upper - phi, pick


@pytest.fixture(scope="module")
def chain_net(tmp_path_factory):
    from tests.checker.nets import save_relu_net

    path = save_relu_net(tmp_path_factory.mktemp("lines") / "chain.onnx",
                         np.random.default_rng(4), 4, [24, 24, 16], 1, False, batch=False)
    return load_network(str(path))


def test_lines_hold_at_1e5_points_and_an_inward_nudge_is_caught(chain_net):
    system = taxinet((8, 8))
    b = _bounds(system, chain_net, range(16))
    lo_slack, hi_slack, pick = _line_slack(system, chain_net, b)
    assert lo_slack.min() >= 0.0 and hi_slack.min() >= 0.0
    # the lines are tight enough that moving each offset inwards by twice the bounds'
    # tolerance (0.05 deg: where the tree stops) breaks them at a sampled point in most cells
    nudge = 2 * ControlBoundsOptions().tolerance_deg
    caught_lo = np.zeros(16, dtype=bool)
    caught_hi = np.zeros(16, dtype=bool)
    np.logical_or.at(caught_lo, pick, lo_slack < nudge)
    np.logical_or.at(caught_hi, pick, hi_slack < nudge)
    assert caught_lo.mean() >= 0.75 and caught_hi.mean() >= 0.75, (caught_lo, caught_hi)


def test_lines_records_round_trip_and_bad_records_are_refused(chain_net):
    system = taxinet((8, 8))
    b = _bounds(system, chain_net, range(4), boxes=20)
    models = [{"id": f"cell_{k}", "control_lines": b.lines.cell_dict(i)}
              for i, k in enumerate(b.cells)] + [{"id": "cell_9", "control_lines": None}]
    got = lines_from_store(models)
    assert sorted(got) == sorted(int(k) for k in b.cells)
    for i, k in enumerate(b.cells):
        assert np.array_equal(got[int(k)][0], b.lines.lower[i])
        assert np.array_equal(got[int(k)][1], b.lines.upper[i])
    for bad in ([0.0, 1.0, float("nan")], [0.0, float("inf"), 1.0], [0.0, 1.0, float("inf")]):
        with pytest.raises(ValueError, match="finite"):
            line_pair({"lower": bad, "upper": [0.0, 1.0, 2.0]})
    lo, _ = line_pair({"lower": [0.0, 1.0, float("-inf")], "upper": [0.0, 1.0, 2.0]})
    assert lo[-1] == -np.inf          # vacuous, still valid


def test_of_two_runs_the_tighter_pair_is_kept_per_cell():
    from reach.engine.bounds.cell_lines import tighter_lines

    a = {1: (np.array([0.0, 0.0, -1.0]), np.array([0.0, 0.0, 1.0])),
         2: (np.array([1.0, 0.0, -0.5]), np.array([1.0, 0.0, 0.5]))}
    b = {1: (np.array([2.0, 0.0, -0.2]), np.array([2.0, 0.0, 0.2])),
         2: (np.array([0.0, 0.0, -3.0]), np.array([0.0, 0.0, 3.0])),
         3: (np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))}
    got = tighter_lines([a, b], {1: np.zeros(2), 2: np.ones(2), 3: np.zeros(2)})
    assert got[1][1][-1] == 0.2 and got[2][1][-1] == 0.5 and 3 in got


def _gamma_check(system, net, centre_index, seed, boxes=60, n=100_000):
    """A γ over about 3 x 3 cells around ``centre_index`` (not aligned to the grid), a model
    fit to samples on it, U from lines and from constants, and the sampled residuals."""
    grid = system.grid
    rng = np.random.default_rng(seed)
    box = grid.box(grid.flat_of(centre_index))
    w = box[:, 1] - box[:, 0]
    gamma = np.stack([box[:, 0] - (0.6 + rng.random(2)) * w,
                      box[:, 1] + (0.6 + rng.random(2)) * w], axis=1)
    gamma = np.stack([np.maximum(gamma[:, 0], grid.low), np.minimum(gamma[:, 1], grid.high)], 1)
    cells, _ = grid.cells_touching(gamma)
    b = _bounds(system, net, cells, boxes)
    lines, consts = b.lines.as_map(), {int(k): (lo, hi) for k, lo, hi in zip(b.cells, b.lo, b.hi)}
    c = system.contract
    s = gamma[:, 0] + rng.random((n, 2)) * (gamma[:, 1] - gamma[:, 0])
    z = np.array(c.latent_low) + rng.random((n, c.n_latent)) * (
        np.array(c.latent_high) - np.array(c.latent_low))
    phi = NetworkEvaluator(net)(c.network_input(s, z))
    design = np.concatenate([s, np.ones((n, 1))], axis=1)
    coef, *_ = np.linalg.lstsq(design, phi, rcond=None)
    a, icpt = coef[:2], float(coef[2])
    res = phi - s @ a - icpt
    u_lines = residual_bounds_from_lines(system, gamma, a, icpt, lines, consts)
    u_const = residual_bounds_from_cells(system, gamma, a, icpt, consts)
    u_only = residual_bounds_from_lines(system, gamma, a, icpt, lines)
    return res, u_lines, u_const, u_only


def test_u_from_lines_contains_1e5_residuals_on_the_default_network():
    net = load_network(str(DEFAULT_NET))
    system = taxinet((128, 128))        # the paper's cells: CROWN is cheap on them
    res, u_lines, u_const, u_only = _gamma_check(system, net, (80, 45), 0, boxes=40)
    assert u_lines[0] <= res.min() and res.max() <= u_lines[1], (u_lines, res.min(), res.max())
    assert u_only[0] <= res.min() and res.max() <= u_only[1]
    # never wider than the constant-bounds U (each cell's side is the tighter of the two)
    assert u_const[0] <= u_lines[0] and u_lines[1] <= u_const[1]


@pytest.mark.shared
@pytest.mark.slow
def test_u_from_lines_contains_1e5_residuals_on_the_paper_network():
    if not PAPER_NET.exists():
        pytest.skip("needs ../shared/taxinet/AllInOne.onnx")
    net = load_network(str(PAPER_NET))
    system = taxinet((128, 128))
    for index, seed in (((64, 64), 2), ((30, 97), 3)):
        res, u_lines, u_const, u_only = _gamma_check(system, net, index, seed, boxes=40)
        assert u_lines[0] <= res.min() and res.max() <= u_lines[1], (u_lines, res.min())
        assert u_only[0] <= res.min() and res.max() <= u_only[1]
        assert u_const[0] <= u_lines[0] and u_lines[1] <= u_const[1]


def test_a_u_shrunk_by_one_percent_is_caught_on_a_state_linear_controller(tmp_path):
    """φ = 0.5 z1 + 0.3 relu(z2) − 4.7 p̂ − 7.6 θ̂: with the true slope, the sound U from lines
    is the latent term's range [−0.4, 0.64] up to the bounds' tolerance, so the residuals of
    10^5 samples (the latent corners among them) fill it: shrunk by 1 % it is broken."""
    from tests.reach.conftest import write_controller

    net = load_network(str(write_controller(tmp_path / "lin.onnx")))
    system = taxinet((128, 128))
    grid, c = system.grid, system.contract
    cells = [grid.flat_of((i, j)) for i in range(62, 66) for j in range(62, 66)]
    b = compute_control_bounds(system, NetworkEvaluator(net), np.array(cells),
                               ControlBoundsOptions(max_boxes_per_cell=200, tolerance_deg=0.005),
                               network_bounder(net))
    box0, box1 = grid.box(cells[5]), grid.box(cells[10])
    gamma = np.stack([box0[:, 0] + 0.3 * (box0[:, 1] - box0[:, 0]),
                      box1[:, 1] - 0.2 * (box1[:, 1] - box1[:, 0])], axis=1)
    a = -np.array([4.7, 7.6]) / np.asarray(c.state_scale)
    u = residual_bounds_from_lines(system, gamma, a, 0.0, b.lines.as_map())
    rng = np.random.default_rng(5)
    n = 100_000
    s = gamma[:, 0] + rng.random((n, 2)) * (gamma[:, 1] - gamma[:, 0])
    z = rng.uniform(-0.8, 0.8, (n, 2))
    z[:4] = [[-0.8, -0.8], [-0.8, 0.8], [0.8, -0.8], [0.8, 0.8]]
    res = NetworkEvaluator(net)(c.network_input(s, z)) - s @ a

    def outside(lo, hi):
        return int(np.sum((res < lo) | (res > hi)))
    assert outside(*u) == 0
    mid, half = 0.5 * (u[0] + u[1]), 0.5 * (u[1] - u[0])
    assert outside(mid - 0.99 * half, mid + 0.99 * half) > 0
    assert u[1] - u[0] < 1.01 * (res.max() - res.min())


def test_compiled_beta_gives_numpys_numbers_bit_for_bit():
    """The slope search's β in compiled loops (cell_lines._beta_at) against the numpy form,
    on random pieces with zero slopes, thin and unsorted-looking segments."""
    from reach.engine.bounds import cell_lines as cl

    if cl._beta_loops is None:
        pytest.skip("numba not installed")
    rng = np.random.default_rng(0)
    for t in range(200):
        n_pieces, n_s = int(rng.integers(1, 300)), int(rng.integers(1, 5))
        n_seg = int(rng.integers(1, min(n_pieces, 25) + 1))
        cuts = np.sort(rng.choice(np.arange(1, n_pieces), size=n_seg - 1, replace=False)) \
            if n_seg > 1 else np.zeros(0, dtype=int)
        starts = np.r_[0, cuts].astype(int)
        cell = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, n_pieces]))
        g = rng.standard_normal((n_pieces, n_s))
        g[rng.random(g.shape) < 0.3 * (t % 2)] = 0.0
        alpha = rng.standard_normal((starts.size, n_s))
        lo = rng.standard_normal((n_pieces, n_s + 2))[:, 2:]         # a strided view too
        hi = lo + rng.random((n_pieces, n_s))
        h = rng.standard_normal(n_pieces)
        assert np.array_equal(cl._beta_at(alpha, cell, starts, lo, hi, g, h),
                              cl._beta(g - alpha[cell], starts, lo, hi, h))
