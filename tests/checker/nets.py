"""Random small ReLU networks and properties for the engine tests (saved as real ONNX files)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from checker.io.onnx_graph import Network, load_network
from checker.spec import Disjunct, Query, Spec
from tests.helpers import save_gemm_chain


def save_relu_net(path: Path, rng: np.random.Generator, n_in: int, widths: list[int],
                  n_out: int, skip: bool = False, batch: bool = True) -> Path:
    """Gemm/Relu chain (float32 weights); ``skip`` adds Gemm(x) to the output (a DAG)."""
    dims = [n_in] + widths + [n_out]
    if not skip:                           # a plain chain: the shared builder
        layers = [(rng.normal(size=(dims[i + 1], dims[i])) / np.sqrt(dims[i]),
                   rng.normal(size=dims[i + 1]) * 0.3) for i in range(len(dims) - 1)]
        return save_gemm_chain(path, layers, batch=1 if batch else None)
    nodes, inits, prev = [], [], "x"
    for i in range(len(dims) - 1):
        w = rng.normal(size=(dims[i + 1], dims[i])) / np.sqrt(dims[i])
        b = rng.normal(size=dims[i + 1]) * 0.3
        inits += [numpy_helper.from_array(w.astype(np.float32), f"W{i}"),
                  numpy_helper.from_array(b.astype(np.float32), f"b{i}")]
        out = f"z{i}" if i < len(dims) - 2 or skip else "y"
        nodes.append(helper.make_node("Gemm", [prev, f"W{i}", f"b{i}"], [out], transB=1))
        if i < len(dims) - 2:
            nodes.append(helper.make_node("Relu", [out], [f"h{i}"]))
            prev = f"h{i}"
    if skip:
        ws = rng.normal(size=(n_out, n_in)) * 0.5
        inits.append(numpy_helper.from_array(ws.astype(np.float32), "Ws"))
        inits.append(numpy_helper.from_array(np.zeros(n_out, np.float32), "bs"))
        nodes.append(helper.make_node("Gemm", ["x", "Ws", "bs"], ["zs"], transB=1))
        nodes.append(helper.make_node("Add", [f"z{len(dims) - 2}", "zs"], ["y"]))
    shape_in, shape_out = ([1, n_in], [1, n_out]) if batch else (["N", n_in], ["N", n_out])
    g = helper.make_graph(nodes, "rand",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, shape_in)],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, shape_out)],
                          inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), path)
    return path


def random_case(tmp: Path, seed: int, n_in: int = 2, widths=(6, 6), n_out: int = 2,
                skip: bool | None = None) -> tuple[Network, Spec]:
    """A random network on disk and a random joint (X, Y) property with 1-2 disjuncts."""
    rng = np.random.default_rng(seed)
    skip = bool(rng.integers(2)) if skip is None else skip
    path = save_relu_net(tmp / f"net{seed}.onnx", rng, n_in, list(widths), n_out, skip,
                         batch=bool(rng.integers(2)))
    net = load_network(str(path))
    lo = rng.uniform(-1.0, 0.0, n_in)
    box = np.stack([lo, lo + rng.uniform(0.2, 1.5, n_in)], axis=1)
    xs = box[:, 0] + rng.random((400, n_in)) * (box[:, 1] - box[:, 0])
    disjuncts = []
    for _ in range(int(rng.integers(1, 3))):
        m = int(rng.integers(1, 3))
        a_y = rng.normal(size=(m, n_out))
        a_x = rng.normal(size=(m, n_in)) * float(rng.integers(2))
        vals = xs @ a_x.T + net.evaluate(xs) @ a_y.T
        # thresholds near the low end of the sampled range: some sat, some tight, some unsat
        b = np.quantile(vals, rng.uniform(0.0, 0.05), axis=0) - rng.uniform(-0.05, 0.3, m) * \
            (vals.max(axis=0) - vals.min(axis=0))
        disjuncts.append(Disjunct(a_x, a_y, b))
    return net, Spec(n_in, n_out, (Query(box, tuple(disjuncts)),))


def grid_min_margin(net: Network, query: Query, per_dim: int) -> float:
    """min over a dense grid of the box of the property margin (<= 0: violated there)."""
    from checker.falsify import margins

    axes = [np.linspace(lo, hi, per_dim) for lo, hi in query.input_box]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(axes))
    return float(margins(net, query, pts).min())
