"""Tiny ONNX networks and VNN-LIB properties for the front-end tests (CLI, batch, VNN-COMP).

The network is y = relu(x0) + relu(x1) (2 inputs, 1 output) so verdicts are known by hand on
the box [-1, 1]^2: y in [0, 2], and y - x0 - x1 = relu(-x0) + relu(-x1) in [0, 2].
"""
from __future__ import annotations

import gzip

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

BOX = "(assert (>= X_0 -1))(assert (<= X_0 1))(assert (>= X_1 -1))(assert (<= X_1 1))\n"
HEAD = "(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n"
# Thresholds next to the optimum: a sat case violated by 1e-6 (at a corner, where float32 is
# exact), an unsat case that holds by 1e-5 (just above the float32 margin the verifier must
# keep, ~3e-6 here: 4 x the rounding bound of two float32 layers on |y| <= 2).
PROPS = {
    "sat": HEAD + BOX + "(assert (>= Y_0 1.999999))\n",                # at x = (1, 1): y = 2
    "unsat": HEAD + BOX + "(assert (>= Y_0 2.00001))\n",               # max is 2
    "joint_sat": HEAD + BOX + "(assert (>= (- Y_0 (+ X_0 X_1)) 1.999999))\n",  # (-1, -1): 2
    "joint_unsat": HEAD + BOX + "(assert (<= (- Y_0 X_0 X_1) -0.00001))\n",    # min is 0
    "malformed": HEAD + BOX + "(assert (>= Y_0))\n",
    "empty_box": HEAD + "(assert (>= X_0 1))(assert (<= X_0 0))(assert (>= X_1 -1))"
                 "(assert (<= X_1 1))(assert (>= Y_0 0))\n",
    "three_inputs": HEAD + "(declare-const X_2 Real)\n" + BOX +
                    "(assert (>= X_2 0))(assert (<= X_2 1))(assert (>= Y_0 0))\n",
}


def write_net(path, kind: str = "ok", gz: bool = False) -> str:
    """Save the network: kind 'ok', 'nan' (a NaN weight) or 'unsupported' (an operator the
    reader refuses: Softmax)."""
    w1 = np.eye(2, dtype=np.float32)
    if kind == "nan":
        w1[0, 1] = np.nan
    w2 = np.ones((1, 2), dtype=np.float32)
    act = "Softmax" if kind == "unsupported" else "Relu"
    nodes = [helper.make_node("Gemm", ["x", "W1"], ["h"], transB=1, name="fc1"),
             helper.make_node(act, ["h"], ["r"], name="act"),
             helper.make_node("Gemm", ["r", "W2"], ["y"], transB=1, name="fc2")]
    g = helper.make_graph(nodes, "tiny", [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                                         [1, 2])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1])],
                          [numpy_helper.from_array(w1, "W1"), numpy_helper.from_array(w2, "W2")])
    data = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]).SerializeToString()
    path = str(path) + (".gz" if gz else "")
    with (gzip.open(path, "wb") if gz else open(path, "wb")) as fh:
        fh.write(data)
    return path


def write_prop(path, name: str, gz: bool = False) -> str:
    """Save PROPS[name] (gzipped when asked); returns the path written."""
    path = str(path) + (".gz" if gz else "")
    with (gzip.open(path, "wt") if gz else open(path, "w")) as fh:
        fh.write(PROPS[name])
    return path


def onnxruntime_y(onnx_path: str, x) -> np.ndarray:
    """The network's float32 output at x by onnxruntime (independent of the checker)."""
    import onnxruntime as ort
    data = gzip.open(onnx_path, "rb").read() if onnx_path.endswith(".gz") else onnx_path
    sess = ort.InferenceSession(data, providers=["CPUExecutionProvider"])
    return sess.run(None, {"x": np.asarray(x, dtype=np.float32).reshape(1, 2)})[0].ravel()


__all__ = ["BOX", "HEAD", "PROPS", "write_net", "write_prop", "onnxruntime_y", "onnx"]
