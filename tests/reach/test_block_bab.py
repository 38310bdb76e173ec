"""One BaB tree per block of cells: grouping, soundness, and per-cell bounds from shared leaves."""
from __future__ import annotations

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from reach.engine.bounds.block_bab import block_order, make_blocks
from reach.base.options import ControlBoundsOptions
from reach.engine.bounds.control_bounds import compute_control_bounds, cross_check, network_bounder
from reach.engine.abstraction.network_eval import NetworkEvaluator
from reach.systems.taxinet import taxinet


@pytest.fixture(scope="module")
def chain_net(tmp_path_factory):
    from tests.checker.nets import save_relu_net

    path = save_relu_net(tmp_path_factory.mktemp("blk") / "chain.onnx",
                         np.random.default_rng(21), 4, [24, 24, 16], 1, False, batch=False)
    return load_network(str(path))


def _boxes(system, cells):
    return np.stack([system.contract.input_box(system.grid.box(int(k))) for k in cells])


def test_blocks_are_whole_aligned_squares_and_the_rest_single():
    system = taxinet((4, 4))
    grid = system.grid
    cells = [grid.flat_of(ij) for ij in [(0, 0), (0, 1), (1, 0), (1, 1), (2, 2), (2, 3), (3, 2)]]
    idx = np.array([grid.index_of(k) for k in cells])
    blocks = make_blocks(idx, _boxes(system, cells), 2)
    assert sorted(blocks.sizes.tolist()) == [1, 1, 1, 4]      # (2..3, 2..3) lacks (3, 3)
    b = int(np.argmax(blocks.sizes))
    members = blocks.members[b]
    boxes = blocks.cell_boxes[members]
    # the root is the hull of its cells, and contains each exactly
    np.testing.assert_array_equal(blocks.roots[b, :, 0], boxes[..., 0].min(axis=0))
    np.testing.assert_array_equal(blocks.roots[b, :, 1], boxes[..., 1].max(axis=0))
    assert make_blocks(idx, _boxes(system, cells), 1).sizes.tolist() == [1] * 7
    # ordering: whole blocks first and contiguous, nothing lost
    order = block_order(list(reversed(cells)), grid, 2)
    assert sorted(order) == sorted(cells) and set(order[:4]) == set(cells[:4])
    assert block_order(cells, grid, 1) == cells


@pytest.mark.parametrize("side", [2, 3])
def test_block_bounds_are_sound_and_per_cell(chain_net, side):
    """0 of 10^5 points outside; converged cells end within tol of their own best value; the
    cells of one block get their own bounds (not the block's), close to the per-cell trees'."""
    system = taxinet((6, 6))
    cells = np.arange(system.grid.n_cells)
    ev = NetworkEvaluator(chain_net)
    opts = ControlBoundsOptions(tolerance_deg=0.05, max_boxes_per_cell=400, block_side=side,
                                stuck_splits=2)
    cb = compute_control_bounds(system, ev, cells, opts, network_bounder(chain_net))
    res = cross_check(system, ev, cb, n_points=100_000, seed=3)
    assert res.violations == 0 and res.worst_excess_deg <= 0
    assert cb.converged.mean() > 0.5
    conv = cb.converged
    assert np.all(cb.hi[conv] - cb.sampled_hi[conv] <= opts.tolerance_deg + 1e-12)
    assert np.all(cb.sampled_lo[conv] - cb.lo[conv] <= opts.tolerance_deg + 1e-12)
    first = [system.grid.flat_of((i, j)) for i in range(side) for j in range(side)]
    assert np.unique(np.round(cb.hi[first], 6)).size == len(first)
    single = compute_control_bounds(system, ev, cells, ControlBoundsOptions(
        tolerance_deg=0.05, max_boxes_per_cell=400, stuck_splits=2), network_bounder(chain_net))
    both = conv & single.converged
    np.testing.assert_allclose(cb.hi[both], single.hi[both], atol=0.06)


def test_block_side_stays_out_of_the_options_at_one():
    from reach.base.options import options_to_dict

    assert "block_side" not in options_to_dict(ControlBoundsOptions(block_side=1))
    assert options_to_dict(ControlBoundsOptions(block_side=2))["block_side"] == 2
    with pytest.raises(ValueError, match="block_side"):
        ControlBoundsOptions(block_side=0)


def test_latent_grid_tiles_each_root_exactly():
    """The first grid cuts only the latent dimensions, p^n_latent boxes per root that share
    their edges exactly and end at the root's own bounds (so they cover it: the coverage
    argument of block_bab starts from here)."""
    from reach.engine.bounds.block_bab import _grid_side, latent_grid

    rng = np.random.default_rng(0)
    lo = rng.uniform(-1, 0, (3, 4))
    roots = np.stack([lo, lo + rng.uniform(0.1, 1.7, (3, 4))], axis=-1)
    side = np.array([1, 3, 16])
    g_lo, g_hi, owner = latent_grid(roots, 2, side)
    assert np.bincount(owner).tolist() == [1, 9, 256]
    for b in range(3):
        sel = owner == b
        # state dimensions untouched, latent ones inside the root
        assert np.all(g_lo[sel, 2:] == roots[b, 2:, 0])
        assert np.all(g_hi[sel, 2:] == roots[b, 2:, 1])
        for d in (0, 1):
            edges = np.unique(np.r_[g_lo[sel, d], g_hi[sel, d]])
            assert edges[0] == roots[b, d, 0] and edges[-1] == roots[b, d, 1]
            assert edges.size == side[b] + 1          # shared edges: no gaps, no slivers
        vol = np.prod(g_hi[sel, :2] - g_lo[sel, :2], axis=1).sum()
        assert vol == pytest.approx(np.prod(roots[b, :2, 1] - roots[b, :2, 0]), rel=1e-12)
    # random points of a root all fall in some grid box of it
    for b in range(3):
        x = roots[b, :, 0] + rng.random((500, 4)) * (roots[b, :, 1] - roots[b, :, 0])
        sel = owner == b
        inside = np.all((x[:, None, :] >= g_lo[None, sel]) & (x[:, None, :] <= g_hi[None, sel]),
                        axis=2)
        assert inside.any(axis=1).all()
    assert _grid_side(np.array([2000, 500, 8]), 2).tolist() == [16, 8, 1]
    assert _grid_side(np.array([2000]), 0).tolist() == [1]
    assert latent_grid(roots, 0, np.array([5, 5, 5]))[2].tolist() == [0, 1, 2]


def test_alpha_refined_leaves_stay_sound_and_never_widen(chain_net):
    """alpha-CROWN on the worst open leaves after the budget (``alpha_leaves``): 0 of 10^5
    points outside, each end no looser than without it and tighter in some cells, and each
    cell's lines still below / above φ at every point."""
    from tests.reach.test_cell_lines import _line_slack

    system = taxinet((6, 6))
    cells = np.array(block_order(list(range(system.grid.n_cells)), system.grid, 2))
    ev = NetworkEvaluator(chain_net)
    plain_opts = ControlBoundsOptions(max_boxes_per_cell=30, alpha_leaves=0)
    plain = compute_control_bounds(system, ev, cells, plain_opts, network_bounder(chain_net))
    opts = ControlBoundsOptions(max_boxes_per_cell=30, alpha_leaves=40, alpha_steps=10)
    cb = compute_control_bounds(system, ev, cells, opts, network_bounder(chain_net))
    res = cross_check(system, ev, cb, n_points=100_000, seed=4)
    assert res.violations == 0 and res.worst_excess_deg <= 0
    assert np.all(cb.hi <= plain.hi + 1e-9) and np.all(cb.lo >= plain.lo - 1e-9)
    assert np.any(cb.width < plain.width - 1e-3)
    lo_slack, hi_slack, _ = _line_slack(system, chain_net, cb, seed=2)
    assert lo_slack.min() >= 0.0 and hi_slack.min() >= 0.0
    with pytest.raises(ValueError, match="alpha_steps"):
        ControlBoundsOptions(alpha_steps=-1)


def test_the_known_bounds_pool_reuses_released_slots_before_fresh_ones():
    # released rows were written, so their pages are already touched; fresh ones page-fault
    from reach.engine.bounds.block_bab import KnownBounds, _KnownPool

    pool = _KnownPool(n_relu=3, reuse_margin_below=0.0, capacity=10)
    kb = KnownBounds(np.zeros((4, 3), np.float32), np.ones((4, 3), np.float32), np.arange(4.0),
                     0.0)
    first = pool.put(kb)
    pool.release(first[1:3])
    again = pool.put(KnownBounds(kb.pre_l[:2], kb.pre_u[:2], np.array([7.0, 8.0]), 0.0))
    assert sorted(again.tolist()) == sorted(first[1:3].tolist())
    assert pool.get(again).margin.tolist() == [7.0, 8.0]
    assert pool.get(first[[0, 3]]).margin.tolist() == [0.0, 3.0]
    grown = pool.put(KnownBounds(np.zeros((9, 3), np.float32), np.ones((9, 3), np.float32),
                                 np.full(9, 5.0), 0.0))        # more than is free: the pool grows
    assert len(set(grown.tolist()) | set(first.tolist())) == 9 + 4
