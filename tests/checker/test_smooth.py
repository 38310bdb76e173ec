"""Sigmoid and Tanh: the parallel-line relaxation, bounds, float32 margin and verdicts.

Every relaxation is checked against dense samples of f on its interval (and a planted bug, the
intercepts taken at the ends only, is caught by that check); networks with Sigmoid / Tanh layers
load equal to onnxruntime, their CROWN bounds contain dense samples, the float32 error bound
covers onnxruntime, and the verifier's unsat / sat answers hold (sat replayed in onnxruntime).
"""
from __future__ import annotations

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from checker import smooth
from checker.bounds import crown_pre, interval, linear_lower
from checker.confirm import run_onnx
from checker.float_margin import float32_error
from checker.io.onnx_graph import Sigmoidal, load_network
from checker.options import VerifyOptions
from checker.spec import Disjunct, Query, Spec, Verdict
from checker.verify import verify


def _intervals(rng, n=400):
    c = rng.normal(0, 4, n)
    w = 10 ** rng.uniform(-12, 1.5, n)
    return c - w * rng.random(n), c + w * rng.random(n)


def _lines_hold(kind, l, u, relax, rng):
    k, b_lo, b_up = relax(kind, l, u)
    t = np.concatenate([rng.random((200, l.size)), np.zeros((1, l.size)), np.ones((1, l.size))])
    z = l + t * (u - l)
    f = smooth.activation(kind, z)
    return bool(np.all(k * z + b_lo <= f + 1e-15) and np.all(f <= k * z + b_up + 1e-15))


@pytest.mark.parametrize("kind", ["sigmoid", "tanh"])
def test_parallel_lines_enclose_the_activation(kind):
    rng = np.random.default_rng(0)
    for _ in range(5):
        l, u = _intervals(rng)
        assert _lines_hold(kind, l, u, smooth.relaxation, rng)
    # exact ends, a point, one-sided and wide intervals
    l = np.array([-1.0, 0.0, 2.0, -30.0, -5.0, 3.0])
    u = np.array([1.0, 0.0, 2.5, 30.0, -4.0, 3.0])
    assert _lines_hold(kind, l, u, smooth.relaxation, rng)


@pytest.mark.parametrize("kind", ["sigmoid", "tanh"])
def test_intercepts_from_the_ends_only_are_caught(kind):
    # a planted bug: ignoring the stationary points of f - kz leaves the lines inside f
    def ends_only(kind, l, u):
        k, _, _ = smooth.relaxation(kind, l, u)
        g = [smooth.activation(kind, z) - k * z for z in (l, u)]
        return k, np.minimum(*g), np.maximum(*g)
    rng = np.random.default_rng(1)
    l, u = np.array([-2.0, -3.0, -1.0]), np.array([2.0, 1.0, 4.0])
    assert not _lines_hold(kind, l, u, ends_only, rng)


def _save_mlp(path, rng, acts, n_in=3, width=8, n_out=2):
    dims = [n_in] + [width] * len(acts) + [n_out]
    nodes, inits, cur = [], [], "x"
    for i in range(len(dims) - 1):
        inits += [numpy_helper.from_array(rng.normal(0, 1.2, (dims[i + 1], dims[i]))
                                          .astype(np.float32), f"W{i}"),
                  numpy_helper.from_array(rng.normal(0, 0.5, dims[i + 1]).astype(np.float32),
                                          f"b{i}")]
        out = "y" if i == len(dims) - 2 else f"z{i}"
        nodes.append(helper.make_node("Gemm", [cur, f"W{i}", f"b{i}"], [out], transB=1))
        if i < len(acts):
            nodes.append(helper.make_node(acts[i], [out], [f"h{i}"]))
            cur = f"h{i}"
    g = helper.make_graph(nodes, "mlp", [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                                        [1, n_in])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, n_out])],
                          inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), path)
    return load_network(str(path))


ACTS = [["Tanh", "Sigmoid"], ["Sigmoid", "Relu", "Tanh"], ["Relu", "Tanh"]]


@pytest.mark.parametrize("seed,acts", list(enumerate(ACTS)))
def test_smooth_network_bounds_contain_samples_and_cover_float32(tmp_path, seed, acts):
    rng = np.random.default_rng(seed)
    net = _save_mlp(tmp_path / "n.onnx", rng, acts)
    assert any(isinstance(n, Sigmoidal) for n in net.nodes)
    x = rng.uniform(-2, 2, (50, 3))
    assert np.max(np.abs(net.evaluate(x) - run_onnx(net, x))) < 1e-5
    lo = rng.uniform(-1.5, 0.5, (5, 3))
    hi = lo + rng.uniform(0.01, 1.5, (5, 3))
    bnd = crown_pre(net, lo, hi)
    ibp = interval(net, lo, hi)
    a_y = rng.normal(size=(3, 2))
    lb, _ = linear_lower(net, bnd, np.zeros((3, 3)), a_y, np.zeros(3))
    err = float32_error(net, bnd, np.eye(2))
    for b in range(5):
        xs = lo[b] + rng.random((3000, 3)) * (hi[b] - lo[b])
        vals = net.evaluate_all(xs)
        for k, (l, u) in bnd.pre.items():
            z = vals[net.nodes[k].parent]
            assert np.all(z >= l[b] - 1e-9) and np.all(z <= u[b] + 1e-9)
            il, iu = ibp[net.nodes[k].parent]
            assert np.all(l[b] >= il[b] - 1e-9) and np.all(u[b] <= iu[b] + 1e-9)
        assert np.all(vals[-1] @ a_y.T >= lb[b] - 1e-9)
        x32 = xs[:300].astype(np.float32).astype(np.float64)
        measured = np.abs(run_onnx(net, x32) - net.evaluate(x32)).max(axis=0)
        assert np.all(measured <= err[b])


def test_smooth_network_unsat_proved_and_sat_replayed(tmp_path):
    rng = np.random.default_rng(7)
    net = _save_mlp(tmp_path / "n.onnx", rng, ["Tanh", "Sigmoid"])
    box = np.array([[-0.5, 0.5], [0.0, 0.4], [-0.3, 0.2]])
    xs = box[:, 0] + rng.random((20000, 3)) * (box[:, 1] - box[:, 0])
    y_min = net.evaluate(xs)[:, 0].min()
    opts = VerifyOptions(timeout_s=60)
    for thr, want in ((y_min - 0.02, Verdict.HOLDS), (y_min + 0.02, Verdict.VIOLATED)):
        q = Query(box, (Disjunct(np.zeros((1, 3)), np.eye(2)[:1], np.array([thr])),))
        res = verify(net, Spec(3, 2, (q,)), opts)
        assert res.verdict is want
        if want is Verdict.VIOLATED:
            x, y = res.counterexample
            y_ort = run_onnx(net, x[None])[0]
            assert np.array_equal(y_ort, y) and q.violated_at(x[None], y_ort[None])[0]


def test_smooth_network_round_trips_through_the_cache(tmp_path, monkeypatch):
    from checker.io.network_cache import load_network_cached
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path / "cache"))
    rng = np.random.default_rng(3)
    path = tmp_path / "n.onnx"
    net = _save_mlp(path, rng, ["Sigmoid", "Tanh"])
    first = load_network_cached(str(path))
    again = load_network_cached(str(path))
    x = rng.uniform(-1, 1, (10, 3))
    assert np.array_equal(first.evaluate(x), net.evaluate(x))
    assert np.array_equal(again.evaluate(x), net.evaluate(x))
    assert [type(n) for n in again.nodes] == [type(n) for n in net.nodes]
