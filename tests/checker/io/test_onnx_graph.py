"""The ONNX -> affine/ReLU DAG conversion equals onnxruntime, and bad files fail cleanly."""
from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from onnx import TensorProto, helper, numpy_helper

from checker.errors import InputError
from checker.io.onnx_graph import Affine, Relu, load_network
from tests.conftest import LINEARIZENN


def _ort_rows(path: str, name: str, x: np.ndarray) -> np.ndarray:
    sess = ort.InferenceSession(str(path))
    return np.concatenate([sess.run(None, {name: x[i:i + 1]})[0].reshape(1, -1)
                           for i in range(len(x))])


@pytest.mark.shared
def test_paper_network_equals_onnxruntime(paper_onnx):
    net = load_network(str(paper_onnx))
    assert [type(n) for n in net.nodes[1:]].count(Relu) == 7
    x = np.random.default_rng(0).uniform(-1.6, 1.6, (300, 4)).astype(np.float32)
    ref = _ort_rows(paper_onnx, net.input_name, x)
    # float64 evaluation vs float32 inference: float32 rounding of ~10 layers of magnitude <= 50
    assert np.max(np.abs(net.evaluate(x) - ref)) < 1e-4
    assert np.max(np.abs(net.torch_forward(torch.from_numpy(x)).numpy() - ref)) < 1e-4


@pytest.mark.shared
def test_skip_connected_benchmark_network():
    path = LINEARIZENN / "onnx" / "AllInOne_10_10.onnx"
    if not path.exists():
        pytest.skip("linearizenn not present")
    net = load_network(str(path))
    last = net.nodes[-1]
    assert isinstance(last, Affine) and 0 in last.parents  # the skip connection from the input
    x = np.random.default_rng(1).uniform(-1.6, 1.6, (100, 4)).astype(np.float32)
    assert np.max(np.abs(net.evaluate(x) - _ort_rows(path, net.input_name, x))) < 1e-4


def _save(tmp_path, nodes, inits, in_shape, out_shape, name="m.onnx"):
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                                      in_shape)],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, out_shape)],
                          [numpy_helper.from_array(v.astype(np.float32), k)
                           for k, v in inits.items()])
    p = tmp_path / name
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), p)
    return p


def test_plumbing_ops_equal_onnxruntime(tmp_path):
    rng = np.random.default_rng(2)
    inits = {"W": rng.normal(size=(6, 5)), "b": rng.normal(size=6), "s": rng.normal(size=6),
             "W2": rng.normal(size=(9, 3))}
    nodes = [helper.make_node("Gemm", ["x", "W", "b"], ["h"], transB=1),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("Mul", ["r", "s"], ["m"]),
             helper.make_node("Slice", ["x", "st", "en", "ax"], ["xs"]),
             helper.make_node("Constant", [], ["st"], value=numpy_helper.from_array(
                 np.array([1], dtype=np.int64))),
             helper.make_node("Constant", [], ["en"], value=numpy_helper.from_array(
                 np.array([4], dtype=np.int64))),
             helper.make_node("Constant", [], ["ax"], value=numpy_helper.from_array(
                 np.array([1], dtype=np.int64))),
             helper.make_node("Concat", ["m", "xs"], ["c"], axis=1),
             helper.make_node("Sub", ["c", "c2"], ["y0"]),
             helper.make_node("Neg", ["c"], ["c2"]),
             helper.make_node("MatMul", ["y0", "W2"], ["y"])]
    # topological order: move Constants and Neg before their users
    order = [nodes[i] for i in (4, 5, 6, 0, 1, 2, 3, 7, 9, 8, 10)]
    p = _save(tmp_path, order, inits, [1, 5], [1, 3])
    net = load_network(str(p))
    x = rng.uniform(-2, 2, (50, 5)).astype(np.float32)
    assert np.max(np.abs(net.evaluate(x) - _ort_rows(p, "x", x))) < 1e-4


def test_unsupported_operator_is_named(tmp_path):
    p = _save(tmp_path, [helper.make_node("Softmax", ["x"], ["y"], name="act1")], {}, [1, 3],
              [1, 3])
    with pytest.raises(InputError, match=r"act1.*Softmax.*unsupported operator Softmax"):
        load_network(str(p))


def test_nan_weights_rejected(tmp_path):
    w = np.ones((2, 3))
    w[0, 0] = np.nan
    p = _save(tmp_path, [helper.make_node("MatMul", ["x", "W"], ["y"])], {"W": w.T}, [1, 3],
              [1, 2])
    with pytest.raises(InputError, match="NaN"):
        load_network(str(p))


def test_missing_and_garbage_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        load_network(str(tmp_path / "nope.onnx"))
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"\x00garbage\xff" * 10)
    with pytest.raises(InputError, match="not an ONNX model"):
        load_network(str(bad))


def test_constant_subgraphs_are_folded_at_load(tmp_path):
    # the shape plumbing of torch exports: Shape -> Gather -> Unsqueeze -> Concat -> Reshape,
    # and ConstantOfShape / Where / Cast / Sub / Div on constants
    rng = np.random.default_rng(6)
    i64 = lambda a, n: numpy_helper.from_array(np.array(a, dtype=np.int64), n)  # noqa: E731
    nodes = [
        helper.make_node("Shape", ["x"], ["shp"]),
        helper.make_node("Gather", ["shp", "zero"], ["n"], axis=0),
        helper.make_node("Unsqueeze", ["n", "ax0"], ["n1"]),
        helper.make_node("Concat", ["n1", "minus1"], ["newshape"], axis=0),
        helper.make_node("Reshape", ["x", "newshape"], ["flat"]),
        helper.make_node("ConstantOfShape", ["six"], ["ones"],
                         value=numpy_helper.from_array(np.array([1.0], np.float32))),
        helper.make_node("Greater", ["W0", "zerof"], ["pos"]),
        helper.make_node("Where", ["pos", "W0", "ones"], ["wsel"]),
        helper.make_node("Cast", ["wsel"], ["wc"], to=TensorProto.FLOAT),
        helper.make_node("Sub", ["flat", "mu"], ["centred"]),
        helper.make_node("Div", ["centred", "sd"], ["scaled"]),
        helper.make_node("Mul", ["scaled", "wc"], ["y"]),
    ]
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                                      [1, 2, 3])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)],
                          [i64(0, "zero"), i64([0], "ax0"), i64([-1], "minus1"), i64([6], "six"),
                           numpy_helper.from_array(rng.normal(size=6).astype(np.float32), "W0"),
                           numpy_helper.from_array(np.zeros(1, np.float32), "zerof"),
                           numpy_helper.from_array(rng.normal(size=6).astype(np.float32), "mu"),
                           numpy_helper.from_array(rng.uniform(1, 2, 6).astype(np.float32), "sd")])
    p = tmp_path / "fold.onnx"
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), p)
    net = load_network(str(p))
    assert len(net.nodes) == 2                 # everything folded into one affine map
    x = rng.normal(size=(20, 6)).astype(np.float32)
    ref = np.concatenate([ort.InferenceSession(str(p)).run(None, {"x": xi.reshape(1, 2, 3)})[0]
                          .reshape(1, -1) for xi in x])
    assert np.max(np.abs(net.evaluate(x) - ref)) < 1e-5
