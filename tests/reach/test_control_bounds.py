"""Control bounds per cell: sound ones contain every sampled network value; BaB meets its tol."""
from __future__ import annotations

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from reach.base.options import ControlBoundsMode, ControlBoundsOptions
from reach.engine.bounds.control_bounds import (compute_control_bounds, cross_check,
                                                network_bounder, sampled_bounds)
from reach.engine.abstraction.network_eval import NetworkEvaluator
from reach.systems.taxinet import taxinet
from tests.reach.baseline_helpers import write_random_mlp


@pytest.fixture(scope="module")
def rand_net(tmp_path_factory):
    path = write_random_mlp(tmp_path_factory.mktemp("cb") / "rand.onnx", seed=3)
    return load_network(str(path))


def _dense_range(system, net, k, n=40000, seed=5):
    """Min/max of the network (float64) at n uniform points of cell k × latents."""
    rng = np.random.default_rng(seed)
    box = system.contract.input_box(system.grid.box(k))
    x = rng.uniform(box[:, 0], box[:, 1], (n, box.shape[0]))
    y = net.evaluate(x)[:, 0]
    return y.min(), y.max()


def test_sound_bounds_contain_1e5_points_and_meet_tolerance(rand_net):
    system = taxinet((6, 6))
    cells = np.arange(system.grid.n_cells)
    opts = ControlBoundsOptions(tolerance_deg=0.05, max_boxes_per_cell=4000)
    cb = compute_control_bounds(system, NetworkEvaluator(rand_net), cells, opts,
                                network_bounder(rand_net))
    assert cb.sound and cb.converged.all() and cb.boxes > 2 * cells.size   # BaB did split
    res = cross_check(system, NetworkEvaluator(rand_net), cb, n_points=100_000, seed=11)
    assert res.points == 100_000 and res.violations == 0 and res.worst_excess_deg <= 0
    assert res.mean_width_deg == pytest.approx(float(np.mean(cb.hi - cb.lo)))
    # the tolerance: each end within tol (+ the float32 margin) of a value the network takes
    for i, k in enumerate(cells[:6]):
        lo, hi = _dense_range(system, rand_net, int(k))
        assert cb.lo[i] <= lo and cb.hi[i] >= hi
        assert cb.hi[i] - cb.sampled_hi[i] <= 0.05 + 0.01
        assert cb.sampled_lo[i] - cb.lo[i] <= 0.05 + 0.01


def test_budget_keeps_bounds_sound_but_unconverged(rand_net):
    system = taxinet((4, 4))
    cb = compute_control_bounds(system, NetworkEvaluator(rand_net), np.arange(16),
                                ControlBoundsOptions(max_boxes_per_cell=1),
                                network_bounder(rand_net))
    assert not cb.converged.any()
    assert cross_check(system, NetworkEvaluator(rand_net), cb, 20_000).violations == 0


def test_sampled_mode_is_labelled_unsound_and_inside_sound(rand_net):
    system = taxinet((4, 4))
    ev = NetworkEvaluator(rand_net)
    s = compute_control_bounds(system, ev, np.arange(16),
                               ControlBoundsOptions(mode=ControlBoundsMode.SAMPLED))
    assert not s.sound and s.boxes == 0
    t = compute_control_bounds(system, ev, np.arange(16), ControlBoundsOptions(),
                               network_bounder(rand_net))
    assert np.all(t.lo <= s.lo) and np.all(t.hi >= s.hi)


def test_narrowed_bounds_are_caught_by_the_cross_check(rand_net):
    """The cross-check can fail: sound bounds pulled in by 10 % of their width miss points."""
    from dataclasses import replace

    system = taxinet((4, 4))
    ev = NetworkEvaluator(rand_net)
    cb = compute_control_bounds(system, ev, np.arange(16), ControlBoundsOptions(),
                                network_bounder(rand_net))
    w = cb.hi - cb.lo
    bad = replace(cb, lo=cb.lo + 0.1 * w, hi=cb.hi - 0.1 * w)
    res = cross_check(system, ev, bad, 20_000)
    assert res.violations > 0 and res.worst_excess_deg > 0


def test_sampled_bounds_hit_the_corners():
    boxes = np.array([[[0.0, 1.0], [0.0, 2.0]]])
    lo, hi = sampled_bounds(lambda x: x.sum(axis=1), boxes, 0, np.random.default_rng(0))
    assert lo[0] == 0.0 and hi[0] == 3.0


@pytest.mark.parametrize("kw, msg", [({"tolerance_deg": 0}, "tolerance_deg"),
                                     ({"samples_per_cell": 0}, "samples_per_cell"),
                                     ({"max_boxes_per_cell": 1.5}, "max_boxes_per_cell"),
                                     ({"float_margin_deg": -1.0}, "float_margin_deg"),
                                     ({"mode": "sound"}, "mode")])
def test_options_are_validated(kw, msg):
    with pytest.raises(ValueError, match=msg):
        ControlBoundsOptions(**kw)


def test_sound_mode_needs_a_bounder(rand_net):
    with pytest.raises(ValueError, match="bounder"):
        compute_control_bounds(taxinet((2, 2)), NetworkEvaluator(rand_net), np.arange(4),
                               ControlBoundsOptions())


@pytest.mark.shared
@pytest.mark.slow
def test_paper_network_one_cell_sound(paper_onnx):
    """On AllInOne.onnx, a budgeted sound bound of one cell holds at 20,000 random points."""
    net = load_network(str(paper_onnx))
    system = taxinet()
    k = system.grid.flat_of((64, 64))
    cb = compute_control_bounds(system, NetworkEvaluator(net), np.array([k]),
                                ControlBoundsOptions(max_boxes_per_cell=24, batch_boxes=64),
                                network_bounder(net))
    res = cross_check(system, NetworkEvaluator(net), cb, 20_000)
    assert res.violations == 0 and cb.lo[0] <= cb.sampled_lo[0] <= cb.sampled_hi[0] <= cb.hi[0]


def test_best_first_spends_the_budget_at_the_maximum():
    """A 1-d bump with a natural interval bounder: the budget must go to the bump's top.

    f(x) = -|x - 0.3| on [-1, 1] (other inputs unused): bisecting breadth-first, 200 boxes reach
    depth 7 everywhere (gap 2/128 at the top); worst-first they reach depth ~100 at x = 0.3.
    """
    from reach.engine.bounds.control_bounds import _bab_max

    def f(x):
        return -np.abs(x[:, 0] - 0.3)

    def bounder(lo, hi):
        top = np.where((lo[:, 0] <= 0.3) & (hi[:, 0] >= 0.3), 0.0,
                       np.maximum(-np.abs(lo[:, 0] - 0.3), -np.abs(hi[:, 0] - 0.3)))
        bottom = np.minimum(-np.abs(lo[:, 0] - 0.3), -np.abs(hi[:, 0] - 0.3))
        return bottom, top

    box = np.array([[[-1.0, 1.0], [0.0, 1.0]]])
    opts = ControlBoundsOptions(tolerance_deg=1e-6, max_boxes_per_cell=200)
    bound, best, converged, boxes = _bab_max(+1.0, bounder, f, box, np.array([-5.0]), opts)
    assert bound[0] >= 0.0 and best[0] <= 0.0            # sound: the true max is 0
    assert bound[0] - best[0] <= 1e-3 and boxes <= 200


def test_compiled_and_numpy_engines_give_the_same_bounds(tmp_path):
    """The engine is speed only: same sound bounds (to float64 summation order) either way."""
    from checker import crown_jit
    from tests.checker.nets import save_relu_net

    path = save_relu_net(tmp_path / "chain.onnx", np.random.default_rng(4), 4, [12, 12], 1,
                         False, batch=False)
    rand_net = load_network(str(path))
    assert crown_jit.available(rand_net)
    system = taxinet((4, 4))
    ev = NetworkEvaluator(rand_net)
    opts = ControlBoundsOptions(max_boxes_per_cell=60)
    cells = np.arange(16)
    a = compute_control_bounds(system, ev, cells, opts,
                               network_bounder(rand_net, "auto", inherit=False))
    b = compute_control_bounds(system, ev, cells, opts, network_bounder(rand_net, "numpy"))
    assert a.boxes == b.boxes
    np.testing.assert_allclose(a.lo, b.lo, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(a.hi, b.hi, rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="engine"):
        network_bounder(rand_net, "gpu")


def test_one_sided_bound_is_the_two_sided_bounds_side(tmp_path):
    """The compiled bounder's ``upper(sign, ...)`` (one output row) gives the same bound as the
    two-row call: +1 its upper end, -1 minus its lower end; the numpy one has no such side."""
    from tests.checker.nets import save_relu_net

    path = save_relu_net(tmp_path / "chain.onnx", np.random.default_rng(6), 4, [12, 12, 8], 1,
                         False, batch=False)
    chain = load_network(str(path))
    assert not hasattr(network_bounder(chain, "numpy"), "upper")
    bounder = network_bounder(chain, "auto")
    assert hasattr(bounder, "upper")
    system = taxinet((4, 4))
    box = system.contract.input_box(system.grid.box(5))
    rng = np.random.default_rng(2)
    lo = box[:, 0] + rng.random((64, 4)) * 0.5 * (box[:, 1] - box[:, 0])
    hi = lo + rng.random((64, 4)) * 0.5 * (box[:, 1] - box[:, 0])
    b_lo, b_hi = bounder(lo, hi)
    np.testing.assert_allclose(bounder.upper(+1.0, lo, hi), b_hi, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(bounder.upper(-1.0, lo, hi), -b_lo, rtol=1e-12, atol=1e-12)
    assert np.all(b_lo <= b_hi)


def test_stuck_leaves_split_the_dimension_the_gap_comes_from():
    """f = x0, but the bounder's looseness is the width of x1 (f does not vary along x1 there).

    The gradient rule alone would bisect x0 for ever and never close the gap (it stays >= the
    width of x1); a leaf whose split did not help splits its relatively widest dimension.
    """
    from reach.engine.bounds.control_bounds import _bab_max

    def f(x):
        return x[:, 0] + 1e-9 * x[:, 1]          # x1 moves f (barely): a fallback candidate

    def bounder(lo, hi):
        loose = hi[:, 1] - lo[:, 1]
        return lo[:, 0] - loose, hi[:, 0] + loose

    box = np.array([[[0.0, 1.0], [0.0, 1.0]]])
    opts = ControlBoundsOptions(tolerance_deg=0.05, max_boxes_per_cell=2000, stuck_splits=1)
    bound, best, converged, boxes = _bab_max(+1.0, bounder, f, box, np.array([0.0]), opts)
    assert bound[0] >= 1.0                                  # sound: the true max is 1
    # gradient rule alone: x1 keeps width 1, so the bound stays >= 2
    assert converged[0] and bound[0] - 1.0 <= 0.051 and boxes <= 2000


def test_fallback_after_two_stuck_splits_still_closes_the_gap_and_never_is_live():
    """``stuck_splits``: the fallback waits for that many unhelpful splits in a row.

    Same pathological bounder as above, where every gradient split is wasted: with 2 a leaf
    spends two wasted splits per useful one and ends within 0.1 of the maximum in the budget;
    with a count no leaf reaches, the fallback never fires and the gap stays near 1 (the
    looseness of x1) -- so the option reaches the branching.
    """
    from reach.engine.bounds.control_bounds import _bab_max

    def f(x):
        return x[:, 0] + 1e-9 * x[:, 1]

    def bounder(lo, hi):
        loose = hi[:, 1] - lo[:, 1]
        return lo[:, 0] - loose, hi[:, 0] + loose

    box = np.array([[[0.0, 1.0], [0.0, 1.0]]])
    for splits, gap_at_most in ((2, 0.1), (10**6, None)):
        opts = ControlBoundsOptions(tolerance_deg=0.05, max_boxes_per_cell=2000,
                                    stuck_splits=splits)
        bound, best, converged, boxes = _bab_max(+1.0, bounder, f, box, np.array([0.0]), opts)
        assert bound[0] >= 1.0 and boxes <= 2000            # sound: the true max is 1
        if gap_at_most is None:
            assert bound[0] - 1.0 >= 0.9 and not converged[0]
        else:
            assert bound[0] - 1.0 <= gap_at_most


def test_stuck_splits_two_is_sound_on_a_random_network(rand_net):
    system = taxinet((5, 5))
    cells = np.arange(system.grid.n_cells)
    opts = ControlBoundsOptions(max_boxes_per_cell=300, stuck_splits=2)
    cb = compute_control_bounds(system, NetworkEvaluator(rand_net), cells, opts,
                                network_bounder(rand_net))
    res = cross_check(system, NetworkEvaluator(rand_net), cb, n_points=50_000, seed=4)
    assert res.violations == 0 and cb.boxes > 2 * cells.size
    for i in range(4):
        lo, hi = _dense_range(system, rand_net, int(cells[i]))
        assert cb.lo[i] <= lo and cb.hi[i] >= hi


def test_options_added_later_stay_out_of_the_hash_at_their_old_values():
    """Runs stored before stuck_splits / block_side (both then 1), alpha_leaves / alpha_steps
    (0) and line_split (False) existed keep their options hash (resume, --control-bounds-from):
    at those values the fields are left out, whatever the default."""
    from reach.base.options import options_hash, options_to_dict

    old = options_to_dict(ControlBoundsOptions(max_boxes_per_cell=2000, stuck_splits=1,
                                               block_side=1, alpha_leaves=0, alpha_steps=0,
                                               line_split=False))
    assert set(old) == {"mode", "tolerance_deg", "samples_per_cell", "max_boxes_per_cell",
                        "batch_boxes", "float_margin_deg", "seed"}
    new = options_to_dict(ControlBoundsOptions())
    assert new["stuck_splits"] == 2 and new["block_side"] == 2 and new["line_split"] is True
    assert new["alpha_leaves"] == 50 and new["alpha_steps"] == 10
    assert options_hash(ControlBoundsOptions()) != options_hash(ControlBoundsOptions(
        stuck_splits=1))
    with pytest.raises(ValueError, match="stuck_splits"):
        ControlBoundsOptions(stuck_splits=0)


@pytest.fixture(scope="module")
def chain_net(tmp_path_factory):
    """A plain Affine/ReLU chain (the compiled bounder's case), 4 inputs like TaxiNet's."""
    from tests.checker.nets import save_relu_net

    path = save_relu_net(tmp_path_factory.mktemp("chain") / "chain.onnx",
                         np.random.default_rng(8), 4, [24, 24, 16], 1, False, batch=False)
    return load_network(str(path))


def test_inherited_bounds_are_sound_and_no_wider(chain_net):
    """Halves given their parent's KnownBounds (the default compiled bounder): still 0 of
    10^5 points outside, and on average no wider than the plain BaB's bounds beyond the
    reused float32 margin (at most a tenth of the tolerance per side; per cell the two trees
    differ, so either may end anywhere within the tolerance)."""
    rand_net = chain_net
    system = taxinet((6, 6))
    cells = np.arange(system.grid.n_cells)
    opts = ControlBoundsOptions(tolerance_deg=0.05, max_boxes_per_cell=300)
    ev = NetworkEvaluator(rand_net)
    inh = network_bounder(rand_net)
    assert hasattr(inh, "both_known")
    a = compute_control_bounds(system, ev, cells, opts, inh)
    b = compute_control_bounds(system, ev, cells, opts, network_bounder(rand_net, inherit=False))
    assert cross_check(system, ev, a, n_points=100_000, seed=4).violations == 0
    assert a.converged.mean() >= b.converged.mean()
    assert np.mean(a.width) <= np.mean(b.width) + 2 * 0.1 * opts.tolerance_deg
    both = a.converged & b.converged
    assert np.all(np.abs(a.hi - b.hi)[both] <= 1.1 * opts.tolerance_deg)


def test_a_small_parent_margin_is_reused(chain_net):
    """both_known: a parent margin at or below reuse_margin_below is taken as the half's own
    (sound: valid on the parent box, so on the half); above it the half computes its own."""
    from reach.engine.bounds.control_bounds import KnownBounds

    bd = network_bounder(chain_net)
    system = taxinet((6, 6))
    box = system.contract.input_box(system.grid.box(7))
    lo, hi = box[None, :, 0], box[None, :, 1]
    kb, lin = bd.both_known(lo, hi, KnownBounds.root(1, bd.n_relu, 0.005))
    assert kb.margin[0] > 0 and lin.shape == (1, 2, 5)
    # line 0 bounds max φ, line 1 max -φ: their box minima are at least the plain bounds
    a, c = lin[0, :, :4], lin[0, :, 4]
    low = c + np.minimum(a * lo, a * hi).sum(axis=1)
    plain_lo, plain_hi = bd(lo, hi)
    assert -low[0] + kb.margin[0] <= plain_hi[0] + 1e-12
    assert low[1] - kb.margin[0] >= plain_lo[0] - 1e-12
    reuse = KnownBounds(kb.pre_l, kb.pre_u, np.array([0.004]), 0.005)
    own = KnownBounds(kb.pre_l, kb.pre_u, np.array([0.006]), 0.005)
    kb_r, _ = bd.both_known(lo, hi, reuse)
    kb_o, _ = bd.both_known(lo, hi, own)
    assert kb_r.margin[0] == 0.004 and np.isclose(kb_o.margin[0], kb.margin[0], rtol=1e-6)

