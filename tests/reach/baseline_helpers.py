"""A small random ReLU controller in TaxiNet's contract, for the baseline's tests (no ../shared)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def write_random_mlp(path: Path, seed: int = 0, hidden: int = 12) -> Path:
    """4 -> hidden -> hidden -> 1 ReLU MLP (Gemm): a few degrees plus -4.7 p̂ - 7.6 θ̂.

    Non-linear in every input, so CROWN is not exact on it and branch and bound has work to do.
    """
    rng = np.random.default_rng(seed)
    w1 = rng.normal(0, 1.5, (hidden, 4))
    w2 = rng.normal(0, 1 / np.sqrt(hidden), (hidden, hidden))
    w3 = rng.normal(0, 2 / np.sqrt(hidden), (1, hidden))
    b1, b2 = rng.normal(0, 0.5, hidden), rng.normal(0, 0.5, hidden)
    lin = np.array([[0.0, 0.0, -4.7, -7.6]])
    t = lambda a, n: numpy_helper.from_array(np.asarray(a, np.float32), n)  # noqa: E731
    nodes = [helper.make_node("Gemm", ["input", "w1", "b1"], ["h1"], transB=1),
             helper.make_node("Relu", ["h1"], ["r1"]),
             helper.make_node("Gemm", ["r1", "w2", "b2"], ["h2"], transB=1),
             helper.make_node("Relu", ["h2"], ["r2"]),
             helper.make_node("Gemm", ["r2", "w3", "b3"], ["o1"], transB=1),
             helper.make_node("Gemm", ["input", "wl", "b3"], ["o2"], transB=1),
             helper.make_node("Add", ["o1", "o2"], ["output"])]
    g = helper.make_graph(nodes, "rand", [helper.make_tensor_value_info(
        "input", TensorProto.FLOAT, [1, 4])], [helper.make_tensor_value_info(
            "output", TensorProto.FLOAT, [1, 1])],
        [t(w1, "w1"), t(b1, "b1"), t(w2, "w2"), t(b2, "b2"), t(w3, "w3"), t([0.0], "b3"),
         t(lin, "wl")])
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), str(path))
    return path
