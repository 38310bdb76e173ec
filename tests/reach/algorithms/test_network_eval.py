"""Batched network evaluation equals onnxruntime on the original file (float32 rounding)."""
from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper, numpy_helper

from checker.io.onnx_graph import load_network
from reach.engine.abstraction.network_eval import NetworkEvaluator, macs_per_evaluation


def _ort_rows(path: str, x: np.ndarray) -> np.ndarray:
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    name = sess.get_inputs()[0].name
    return np.array([sess.run(None, {name: r[None].astype(np.float32)})[0].ravel()[0]
                     for r in x])


@pytest.mark.shared
def test_paper_network_matches_onnxruntime(paper_onnx):
    net = load_network(str(paper_onnx))
    ev = NetworkEvaluator(net, batch=16)
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-0.8, 0.8, (60, 2)), rng.uniform(-2, 2, (60, 2))], axis=1)
    got, want = ev(x), _ort_rows(paper_onnx, x)
    assert np.max(np.abs(got - want)) <= 1e-4 * (1 + np.max(np.abs(want)))
    assert ev.evaluations == 60
    assert 190_000 < macs_per_evaluation(net) < 210_000     # README: about 200k multiply-adds


def _skip_net(path) -> None:
    """y = W2 relu(W1 x) + S x: not a chain, so the generic torch_forward is used."""
    rng = np.random.default_rng(1)
    w1, w2, s = rng.normal(size=(3, 5)), rng.normal(size=(5, 1)), rng.normal(size=(3, 1))
    inits = [numpy_helper.from_array(a.astype(np.float32), n)
             for a, n in ((w1, "w1"), (w2, "w2"), (s, "s"))]
    nodes = [helper.make_node("MatMul", ["x", "w1"], ["h"]), helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("MatMul", ["r", "w2"], ["a"]),
             helper.make_node("MatMul", ["x", "s"], ["b"]), helper.make_node("Add", ["a", "b"], ["y"])]
    g = helper.make_graph(nodes, "skip", [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1])], inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), path)


def test_dag_network_matches_onnxruntime(tmp_path):
    path = str(tmp_path / "skip.onnx")
    _skip_net(path)
    ev = NetworkEvaluator(load_network(path))
    assert ev._chain is None
    x = np.random.default_rng(2).normal(size=(20, 3))
    assert np.allclose(ev(x), _ort_rows(path, x), atol=1e-5)
