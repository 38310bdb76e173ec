"""Small ONNX controllers for the pipeline tests (fast, no ../shared needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper


def write_controller(path: Path, n_inputs: int = 4, n_outputs: int = 1) -> Path:
    """phi = 0.5·z1 + 0.3·relu(z2) - 4.7·p̂ - 7.6·θ̂ (p̂, θ̂ the scaled states) as W2 relu(W1 x).

    W1 = [I, -I] makes relu(x) - relu(-x) = x, so the state part is exactly linear and the
    latent term relu(z2) gives a non-trivial residual range U.
    """
    w1 = np.concatenate([np.eye(n_inputs), -np.eye(n_inputs)], axis=1)        # (n, 2n)
    gain = np.zeros(n_inputs)
    gain[: min(4, n_inputs)] = [0.5, 0.0, -4.7, -7.6][: min(4, n_inputs)]
    w2 = np.concatenate([gain, -gain])[:, None] @ np.ones((1, n_outputs))      # (2n, m)
    extra = np.zeros((2 * n_inputs, n_outputs))
    if n_inputs > 1:
        extra[1, :] = 0.3                                                        # + 0.3 relu(z2)
    w2 = w2 + extra
    inits = [numpy_helper.from_array(w1.astype(np.float32), "w1"),
             numpy_helper.from_array(w2.astype(np.float32), "w2")]
    nodes = [helper.make_node("MatMul", ["input", "w1"], ["h"]),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("MatMul", ["r", "w2"], ["output"])]
    g = helper.make_graph(nodes, "tiny", [helper.make_tensor_value_info(
        "input", TensorProto.FLOAT, [1, n_inputs])], [helper.make_tensor_value_info(
            "output", TensorProto.FLOAT, [1, n_outputs])], inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), str(path))
    return path


@pytest.fixture
def tiny_onnx(tmp_path: Path) -> Path:
    """A fast 4-input, 1-output controller in TaxiNet's contract."""
    return write_controller(tmp_path / "tiny.onnx")
