"""Small convolutional ONNX networks for the reader and engine tests (float32 weights)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper


def save_cnn(path: Path, seed: int = 0, pool: str = "max", groups: int = 2,
             opset: int = 13) -> Path:
    """Conv(pad, stride) -> BatchNormalization -> Relu -> MaxPool/AveragePool -> grouped,
    dilated Conv -> Relu -> Flatten -> Gemm, input (1, 1, 6, 6), 3 outputs."""
    rng = np.random.default_rng(seed)
    inits = {
        "W1": rng.normal(0, 0.6, (4, 1, 3, 3)), "B1": rng.normal(0, 0.2, 4),
        "g": rng.uniform(0.5, 1.5, 4), "beta": rng.normal(0, 0.2, 4),
        "mean": rng.normal(0, 0.2, 4), "var": rng.uniform(0.5, 2.0, 4),
        "W2": rng.normal(0, 0.6, (4, 4 // groups, 2, 2)), "B2": rng.normal(0, 0.2, 4),
    }
    pool_node = (helper.make_node("MaxPool", ["r1"], ["p1"], kernel_shape=[2, 2], strides=[1, 1],
                                  pads=[0, 0, 1, 1]) if pool == "max" else
                 helper.make_node("AveragePool", ["r1"], ["p1"], kernel_shape=[2, 2],
                                  strides=[2, 2], pads=[1, 1, 1, 1], count_include_pad=0))
    # shapes: conv1 (stride 1, pad 1) 6x6 -> 6x6; max: 6x6 (pad end 1, stride 1);
    # average: (6 + 2 - 2) / 2 + 1 = 4x4; conv2 (k2, dilation 2): 6 -> 4 or 4 -> 2
    side = 4 if pool == "max" else 2
    inits["W3"] = rng.normal(0, 0.3, (3, 4 * side * side))
    inits["B3"] = rng.normal(0, 0.1, 3)
    nodes = [
        helper.make_node("Conv", ["x", "W1", "B1"], ["c1"], kernel_shape=[3, 3], pads=[1, 1, 1, 1]),
        helper.make_node("BatchNormalization", ["c1", "g", "beta", "mean", "var"], ["n1"],
                         epsilon=1e-3),
        helper.make_node("Relu", ["n1"], ["r1"]),
        pool_node,
        helper.make_node("Conv", ["p1", "W2", "B2"], ["c2"], kernel_shape=[2, 2],
                         dilations=[2, 2], group=groups),
        helper.make_node("Relu", ["c2"], ["r2"]),
        helper.make_node("Flatten", ["r2"], ["f"], axis=1),
        helper.make_node("Gemm", ["f", "W3", "B3"], ["y"], transB=1),
    ]
    g = helper.make_graph(nodes, "cnn",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 1, 6, 6])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 3])],
                          [numpy_helper.from_array(v.astype(np.float32), k)
                           for k, v in inits.items()])
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])
    onnx.checker.check_model(model, full_check=True)
    onnx.save(model, path)
    return path
