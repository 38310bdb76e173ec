"""The compiled chain CROWN (checker.crown_jit) equals the numpy engine and encloses samples."""
import numpy as np
import pytest

from checker import crown_jit
from checker.bounds import crown_pre, linear_lower
from checker.float_margin import float32_error
from checker.io.onnx_graph import load_network

from tests.checker.nets import random_case


def _subboxes(box, rng, n):
    """n random sub-boxes of box (n_in, 2), from thin to the whole box."""
    w = (box[:, 1] - box[:, 0]) * rng.uniform(0.02, 1.0, (n, 1)) ** 2
    lo = box[:, 0] + rng.random((n, len(box))) * (box[:, 1] - box[:, 0] - w)
    return lo, lo + w


def _numpy_rows(net, lo, hi, a_x, a_y):
    bnd = crown_pre(net, lo, hi)
    lb, _ = linear_lower(net, bnd, a_x, a_y, np.zeros(a_y.shape[0]))
    return lb, float32_error(net, bnd, a_y)


def _assert_same(net, lo, hi, a_x, a_y):
    lb, err = _numpy_rows(net, lo, hi, a_x, a_y)
    lb_j, err_j = crown_jit.bound_rows(crown_jit.ChainKernel(net), lo, hi, a_y, a_x)
    scale = 1.0 + np.abs(lb)
    assert np.max(np.abs(lb_j - lb) / scale) < 1e-9
    assert np.max(np.abs(err_j - err) / (1e-300 + np.abs(err))) < 1e-9
    return lb_j, err_j


@pytest.mark.parametrize("seed", range(6))
def test_equals_numpy_engine_and_encloses_samples(tmp_path, seed):
    net, spec = random_case(tmp_path, 700 + seed, n_in=3, widths=(12, 10, 8), n_out=2,
                            skip=False)
    assert crown_jit.available(net)
    rng = np.random.default_rng(seed)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 60)
    a_y, a_x = rng.normal(size=(3, 2)), rng.normal(size=(3, 3))
    lb, err = _assert_same(net, lo, hi, a_x, a_y)
    assert np.all(err > 0)
    # soundness: no sampled point of a box goes below its row bound
    x = lo[:, None, :] + rng.random((lo.shape[0], 200, 3)) * (hi - lo)[:, None, :]
    vals = x @ a_x.T + net.evaluate(x.reshape(-1, 3)).reshape(x.shape[0], 200, 2) @ a_y.T
    assert np.all(vals.min(axis=1) >= lb - 1e-9)


def test_dead_layer_and_point_boxes(tmp_path):
    """Boxes where a whole layer is dead (nothing passes back) and zero-width boxes."""
    net, spec = random_case(tmp_path, 77, n_in=2, widths=(6, 6), n_out=1, skip=False)
    last_relu_affine = [n for n in net.nodes if hasattr(n, "bias")][-2]
    last_relu_affine.bias[:] = -1e6                      # every neuron of the last ReLU dead
    box = np.asarray(spec.queries[0].input_box)
    rng = np.random.default_rng(1)
    lo, hi = _subboxes(box, rng, 10)
    lo = np.vstack([lo, box[:, 0][None]])
    hi = np.vstack([hi, box[:, 0][None]])                 # a point box
    lb, _ = _assert_same(net, lo, hi, np.zeros((2, 2)), np.array([[1.0], [-1.0]]))
    out_bias = net.nodes[-1].bias[0]
    assert np.allclose(lb[:, 0], out_bias) and np.allclose(lb[:, 1], -out_bias)


def test_skip_connections_are_not_available(tmp_path):
    net, _ = random_case(tmp_path, 5, n_in=2, widths=(6, 6), skip=True)
    assert not crown_jit.available(net)
    with pytest.raises(ValueError):
        crown_jit.ChainKernel(net)


def test_bad_shapes_are_refused(tmp_path):
    net, _ = random_case(tmp_path, 6, n_in=2, widths=(6,), n_out=2, skip=False)
    k = crown_jit.ChainKernel(net)
    with pytest.raises(ValueError):
        crown_jit.bound_rows(k, np.zeros((3, 3)), np.ones((3, 3)), np.ones((1, 2)))
    with pytest.raises(ValueError):
        crown_jit.bound_rows(k, np.zeros((3, 2)), np.ones((3, 2)), np.ones((1, 3)))


@pytest.mark.shared
def test_equals_numpy_engine_on_the_paper_network(paper_onnx):
    """Cell-sized boxes of AllInOne.onnx with latent widths from the whole box to 1/64."""
    net = load_network(str(paper_onnx))
    rng = np.random.default_rng(3)
    cell = np.array([20 / 128 / 6.36615, 60 / 128 / 17.247995])
    lo_all, hi_all = [], []
    for wz in (1.6, 0.4, 0.1, 0.025):
        centre = np.c_[rng.uniform(-0.8 + wz / 2, 0.8 - wz / 2, (40, 2)),
                       rng.uniform(-1.4, 1.4, 40), rng.uniform(-1.5, 1.5, 40)]
        half = 0.5 * np.r_[wz, wz, cell]
        lo_all.append(centre - half)
        hi_all.append(centre + half)
    lo, hi = np.vstack(lo_all), np.vstack(hi_all)
    _assert_same(net, lo, hi, np.zeros((2, 4)), np.array([[1.0], [-1.0]]))
