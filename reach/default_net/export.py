"""Compose the generator and the estimator into one ReLU MLP and write it as ONNX.

The exported chain (``../shared/taxinet/README.md`` has the paper's, with width 256): Gemm+Relu
4-w-...-w-16-8-8 (the generator's hidden layers of width w, see ``TrainOptions``), Gemm 8->2
(p̂, θ̂ in m and deg), MatMul with [[-0.74], [-0.44]] (φ = -0.74·p̂ - 0.44·θ̂ in degrees). The
generator's last layer (w -> 128 image pixels, no ReLU) and the estimator's first layer
(128 -> 16, before its first ReLU) are one affine map, so they are folded into one w -> 16 Gemm:
W = W_e1·W_g, b = W_e1·b_g + b_e1 (computed in float64, then stored as float32; the ONNX file is
the network, so the float32 weights *are* the controller that every analysis reads, and nothing
downstream relies on the unrounded values).

Writes go to a temporary file in the target folder and then ``os.replace``, so a killed run never
leaves half a file.
"""
from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

__all__ = ["GAIN", "compose_layers", "forward_layers", "build_model", "write_atomic",
           "write_json_atomic"]

GAIN = np.array([[-0.74], [-0.44]])   # φ = -0.74·p̂ - 0.44·θ̂
OPSET = 13
IR_VERSION = 8


def compose_layers(gen: list[tuple[np.ndarray, np.ndarray]],
                   est: list[tuple[np.ndarray, np.ndarray]]
                   ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Fold the generator's linear image layer into the estimator's first layer.

    ``gen`` and ``est`` are lists of (W (out, in), b (out,)) with a ReLU after every layer but the
    last of each. Returns the composed list with a ReLU after every layer but the last.
    """
    w_img, b_img = (np.asarray(a, np.float64) for a in gen[-1])
    w_e1, b_e1 = (np.asarray(a, np.float64) for a in est[0])
    folded = (w_e1 @ w_img, w_e1 @ b_img + b_e1)
    layers = [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in gen[:-1]]
    layers.append(folded)
    layers += [(np.asarray(w, np.float64), np.asarray(b, np.float64)) for w, b in est[1:]]
    return layers


def forward_layers(layers: list[tuple[np.ndarray, np.ndarray]], x: np.ndarray) -> np.ndarray:
    """Evaluate a ReLU chain (ReLU after all layers but the last), batched, then the gain."""
    h = np.asarray(x, np.float64)
    for k, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if k < len(layers) - 1:
            h = np.maximum(h, 0.0)
    return h @ GAIN


def build_model(layers: list[tuple[np.ndarray, np.ndarray]], metadata: dict[str, str]
                ) -> onnx.ModelProto:
    """ONNX model: input ``input`` [1, 4], output ``output`` [1, 1], float32, opset 13."""
    nodes, inits = [], []
    cur = "input"
    for k, (w, b) in enumerate(layers):
        wn, bn, out = f"main.{2 * k}.weight", f"main.{2 * k}.bias", f"gemm_{k}"
        inits.append(numpy_helper.from_array(np.asarray(w, np.float32), wn))
        inits.append(numpy_helper.from_array(np.asarray(b, np.float32), bn))
        nodes.append(helper.make_node("Gemm", [cur, wn, bn], [out], alpha=1.0, beta=1.0,
                                      transB=1))
        cur = out
        if k < len(layers) - 1:
            nodes.append(helper.make_node("Relu", [cur], [f"relu_{k}"]))
            cur = f"relu_{k}"
    inits.append(numpy_helper.from_array(GAIN.astype(np.float32), "gain"))
    nodes.append(helper.make_node("MatMul", [cur, "gain"], ["output"]))
    n_in = layers[0][0].shape[1]
    graph = helper.make_graph(
        nodes, "taxinet_default",
        [helper.make_tensor_value_info("input", TensorProto.FLOAT, [1, n_in])],
        [helper.make_tensor_value_info("output", TensorProto.FLOAT, [1, 1])],
        initializer=inits)
    model = helper.make_model(graph, producer_name="nncs-conformance reach.default_net",
                              opset_imports=[helper.make_opsetid("", OPSET)])
    model.ir_version = IR_VERSION
    helper.set_model_props(model, metadata)
    onnx.checker.check_model(model)
    return model


def _publish(tmp: str, path: Path) -> None:
    """Give the temporary file the usual mode (mkstemp makes it 0600), then rename it."""
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    os.replace(tmp, path)


def write_atomic(model: onnx.ModelProto, path: Path) -> None:
    """Serialize ``model`` to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".onnx", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(model.SerializeToString())
        _publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json_atomic(obj: dict, path: Path) -> None:
    """Write ``obj`` as indented JSON to ``path`` through a temporary file and ``os.replace``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=".tmp_", suffix=".json", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=2, sort_keys=True)
            fh.write("\n")
        _publish(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
