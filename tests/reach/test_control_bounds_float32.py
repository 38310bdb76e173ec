"""Sound control bounds hold for float32 inference, on a controller float32 visibly rounds.

``network_bounder`` bounds the exact network in float64 and pushes each side out by
``float_safety`` times the derived float32 error bound, so that the interval also holds for
onnxruntime's float32 inference. On an ordinary controller that margin is ~1e-6 deg, below what
any sampled check can see. Here the controller carries a bias of 2^20 that float32 rounds to
1/8 (h = W1 x + 2^20, φ = W2 h - W2 2^20: exactly W2 W1 x, in float32 off by up to ~0.1 deg),
so a margin that is too small (or missing) lets onnxruntime's outputs leave the bounds.
"""
from __future__ import annotations

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from reach.base.options import ControlBoundsOptions
from reach.engine.bounds.control_bounds import (compute_control_bounds, network_bounder,
                                                numpy_bounder)
from reach.engine.abstraction.network_eval import NetworkEvaluator
from reach.systems.taxinet import taxinet
from tests.helpers import ort_eval, save_gemm_chain

BIG = 2.0 ** 20


@pytest.fixture(scope="module")
def big_bias_net(tmp_path_factory):
    """(path, Network) of a 4 -> 6 -> 1 controller whose float32 inference rounds at 1/8."""
    rng = np.random.default_rng(4)
    w1 = rng.integers(-16, 17, (6, 4)) / 8.0
    w2 = rng.choice([-1.0, -0.5, 0.5, 1.0], (1, 6))
    b1 = np.full(6, BIG)
    path = save_gemm_chain(tmp_path_factory.mktemp("f32") / "big.onnx",
                           [(w1, b1), (w2, -(w2 @ b1))], input_name="input", output_name="output")
    return path, load_network(str(path))


def _points(box: np.ndarray, n: int, rng) -> np.ndarray:
    """n uniform points of the box (n_in, 2), its 2^n_in corners first."""
    corners = np.array(np.meshgrid(*box, indexing="ij")).reshape(box.shape[0], -1).T
    return np.concatenate([corners, box[:, 0] + rng.random((n, box.shape[0]))
                           * (box[:, 1] - box[:, 0])])


@pytest.mark.parametrize("engine", ["auto", "numpy"])
def test_bounder_holds_for_onnxruntime_on_small_boxes(big_bias_net, engine):
    """On boxes 1e-2 wide, [lo, hi] contains onnxruntime at every point tried."""
    path, net = big_bias_net
    bound = network_bounder(net, engine=engine) if engine == "auto" else numpy_bounder(net)
    rng = np.random.default_rng(0)
    centre = rng.uniform(-0.8, 0.8, (24, 4))
    lo, hi = centre - 5e-3, centre + 5e-3
    b_lo, b_hi = bound(lo, hi)
    worst = 0.0
    for i in range(len(lo)):
        y = ort_eval(path, _points(np.stack([lo[i], hi[i]], axis=1), 200, rng))[:, 0]
        assert b_lo[i] <= y.min() and y.max() <= b_hi[i], (i, b_lo[i], y.min(), y.max(), b_hi[i])
        exact = net.evaluate(_points(np.stack([lo[i], hi[i]], axis=1), 0, rng))[:, 0]
        worst = max(worst, float(np.max(np.abs(y[:16] - exact))))
    assert worst > 0.01            # float32 did round by far more than float64's bounds do


def test_cell_bounds_hold_for_onnxruntime(big_bias_net):
    """compute_control_bounds (block trees, compiled bounder) holds onnxruntime's outputs."""
    path, net = big_bias_net
    system = taxinet((4, 4))
    cells = np.arange(system.grid.n_cells)
    cb = compute_control_bounds(system, NetworkEvaluator(net), cells,
                                ControlBoundsOptions(tolerance_deg=1e-3, max_boxes_per_cell=200),
                                network_bounder(net))
    rng = np.random.default_rng(1)
    for i, k in enumerate(cells):
        box = system.contract.input_box(system.grid.box(int(k)))
        y = ort_eval(path, _points(box, 1500, rng))[:, 0]
        assert cb.lo[i] <= y.min() and y.max() <= cb.hi[i], (int(k), cb.lo[i], y.min(),
                                                             y.max(), cb.hi[i])
