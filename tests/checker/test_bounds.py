"""IBP, CROWN, alpha-CROWN and the float32 error bound contain what dense sampling sees."""
from __future__ import annotations

import numpy as np
import pytest

from checker.alpha import optimize_alpha
from checker.bounds import crown_pre, interval, linear_lower
from checker.float_margin import float32_error
from checker.confirm import run_onnx
from tests.checker.nets import save_relu_net
from tests.conftest import LINEARIZENN, PAPER_ONNX
from checker.io.onnx_graph import load_network


def _boxes(rng, n_in, k):
    lo = rng.uniform(-1, 0.5, (k, n_in))
    return lo, lo + rng.uniform(0.01, 1.0, (k, n_in))


@pytest.mark.parametrize("seed", range(12))
def test_bounds_contain_samples(tmp_path, seed):
    rng = np.random.default_rng(seed)
    n_in = int(rng.integers(1, 5))
    net = load_network(str(save_relu_net(tmp_path / "n.onnx", rng, n_in, [8, 7, 6], 3,
                                         skip=bool(seed % 2))))
    lo, hi = _boxes(rng, n_in, 6)
    ibp = interval(net, lo, hi)
    bnd = crown_pre(net, lo, hi)
    a_x, a_y = rng.normal(size=(4, n_in)), rng.normal(size=(4, 3))
    c = rng.normal(size=4)
    lb, a0 = linear_lower(net, bnd, a_x, a_y, c)
    lb_alpha, _ = optimize_alpha(net, bnd, a_x, a_y, c, 10, lb, a0)
    assert np.all(lb_alpha >= lb)
    for b in range(len(lo)):
        x = lo[b] + rng.random((3000, n_in)) * (hi[b] - lo[b])
        x = np.concatenate([x, lo[b:b + 1], hi[b:b + 1]])
        vals = net.evaluate_all(x)
        for k, (l, u) in bnd.pre.items():
            z = vals[net.nodes[k].parent]
            assert np.all(z >= l[b] - 1e-9) and np.all(z <= u[b] + 1e-9)
            il, iu = ibp[net.nodes[k].parent]
            assert np.all(l[b] >= il[b] - 1e-9) and np.all(u[b] <= iu[b] + 1e-9)
        rows = x @ a_x.T + vals[-1] @ a_y.T + c
        assert np.all(rows.min(axis=0) >= lb_alpha[b] - 1e-9)


def test_known_bounds_keep_children_monotone(tmp_path):
    rng = np.random.default_rng(5)
    net = load_network(str(save_relu_net(tmp_path / "n.onnx", rng, 2, [16, 16, 16], 1)))
    lo, hi = np.array([[-1.0, -1.0]]), np.array([[1.0, 1.0]])
    parent = crown_pre(net, lo, hi)
    child = crown_pre(net, lo, np.array([[0.0, 1.0]]), known=parent.pre)
    for k in parent.pre:
        assert np.all(child.pre[k][0] >= parent.pre[k][0])
        assert np.all(child.pre[k][1] <= parent.pre[k][1])


def _ort_error_check(net, lo, hi, rng, n=300):
    bnd = crown_pre(net, lo, hi)
    a_y = np.eye(net.n_outputs)
    err = float32_error(net, bnd, a_y)[0]
    x = (lo[0] + rng.random((n, net.n_inputs)) * (hi[0] - lo[0])).astype(np.float32)
    measured = np.abs(run_onnx(net, x) - net.evaluate(x.astype(np.float64))).max(axis=0)
    assert np.all(measured <= err), (measured, err)
    return measured, err


@pytest.mark.parametrize("seed", range(4))
def test_float32_error_bound_covers_onnxruntime(tmp_path, seed):
    rng = np.random.default_rng(seed)
    net = load_network(str(save_relu_net(tmp_path / "n.onnx", rng, 3, [64, 64, 64], 2)))
    _ort_error_check(net, np.array([[-1.0, -1, -1]]), np.array([[1.0, 1, 1]]), rng)


@pytest.mark.shared
def test_float32_error_bound_on_linearizenn():
    path = LINEARIZENN / "onnx" / "AllInOne_10_10.onnx"
    if not path.exists():
        pytest.skip("linearizenn not present")
    net = load_network(str(path))
    lo = np.array([[0.0, 0.0, -1.3253693580627441, -1.4675618410110474]])
    hi = np.array([[0.2, 0.2, -1.3008254766464233, -1.4403847455978394]])
    measured, err = _ort_error_check(net, lo, hi, np.random.default_rng(0))
    assert np.all(err < 0.05)   # small against the instances' margins (>= 0.3 deg), BaB-sized box


@pytest.mark.parametrize("seed", range(4))
def test_float32_error_bound_covers_onnxruntime_on_small_boxes(tmp_path, seed):
    """Small boxes, where most ReLUs are dead and the bound counts only live terms."""
    rng = np.random.default_rng(100 + seed)
    net = load_network(str(save_relu_net(tmp_path / "n.onnx", rng, 4, [256, 256, 64], 2)))
    for _ in range(5):
        lo = rng.uniform(-1.0, 1.0, (1, 4)) * 30.0          # large inputs: larger roundings
        _ort_error_check(net, lo, lo + 0.01, rng, n=200)      # asserts measured <= bound


@pytest.mark.shared
def test_float32_error_bound_on_taxinet_small_boxes():
    """AllInOne (the conformance network): covered at BaB-leaf-sized boxes, and small there."""
    if not PAPER_ONNX.exists():
        pytest.skip("taxinet network not present")
    net = load_network(str(PAPER_ONNX))
    rng = np.random.default_rng(3)
    for _ in range(4):
        lo = np.concatenate([rng.uniform(-0.8, 0.7, 2), rng.uniform(-1.5, 1.4, 2)])[None]
        measured, err = _ort_error_check(net, lo, lo + np.array([0.05, 0.05, 0.01, 0.02]), rng)
        assert np.all(err < 0.01)


def _cancelling_net(path):
    """x -> 4 big ReLUs that cancel in the output, plus 200 ReLUs that are dead on x > 0.

    The output's float32 rounding is a large share of the bound here (measured/bound ~ 0.1),
    so an under-counted rounding term would show; the dead neurons exercise the live count.
    """
    from onnx import TensorProto, helper, numpy_helper
    import onnx

    big = np.array([1.0, 1.0 + 2 ** -20, 1.0, 1.0 + 2 ** -21]) * 3e3
    w1 = np.concatenate([big, -np.ones(200)])[:, None].astype(np.float32)
    b1 = np.concatenate([np.zeros(4), -np.ones(200)]).astype(np.float32)
    w2 = np.concatenate([[1.0, -1.0, 1.0, -1.0], np.full(200, 5.0)])[None].astype(np.float32)
    inits = [numpy_helper.from_array(a, n) for a, n in
             ((w1, "W1"), (b1, "b1"), (w2, "W2"), (np.zeros(1, np.float32), "b2"))]
    nodes = [helper.make_node("Gemm", ["x", "W1", "b1"], ["z"], transB=1),
             helper.make_node("Relu", ["z"], ["h"]),
             helper.make_node("Gemm", ["h", "W2", "b2"], ["y"], transB=1)]
    g = helper.make_graph(nodes, "cancel",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 1])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1])], inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), path)
    return path


def test_float32_error_bound_is_close_where_rounding_dominates(tmp_path):
    net = load_network(str(_cancelling_net(tmp_path / "c.onnx")))
    measured, err = _ort_error_check(net, np.array([[0.5]]), np.array([[1.0]]),
                                     np.random.default_rng(0), n=20000)
    assert np.all(err < 20.0 * measured)     # sound (checked above) and not far above
