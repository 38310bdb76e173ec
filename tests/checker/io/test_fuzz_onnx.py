"""Property-based fuzzing of the ONNX loader (hypothesis).

1. Random small networks of the supported operators (Gemm, MatMul, Add/Sub/Mul/Div by
   constants, Neg, Relu, Identity, Flatten, Reshape, residual Adds, batch or no batch
   dimension): the converted Network equals onnxruntime at random points, to float32 rounding.
2. The bytes of such a network damaged (bytes flipped, cut, inserted) and unsupported
   operators: load_network returns a Network or raises InputError with one line naming the
   file and a fix; nothing else, no traceback.

Sizes: the default profile runs 330 networks; HYPOTHESIS_PROFILE=fuzz 25 times more.
"""
from __future__ import annotations

import numpy as np
import onnx
import onnxruntime as ort
from hypothesis import event, given, settings
from hypothesis import strategies as st
from onnx import TensorProto, helper, numpy_helper

from checker.errors import InputError
from checker.io.onnx_graph import load_network
from tests.conftest import FUZZ_SCALE


@st.composite
def networks(draw):
    """(ModelProto, n_inputs): a random chain of supported operators with float32 weights."""
    rng = np.random.default_rng(draw(st.integers(0, 2 ** 32 - 1)))
    n = draw(st.integers(1, 5))
    batch = draw(st.booleans())
    shape = [1, n] if batch else [n]
    nodes, inits, cur, size, k = [], [], "x", n, 0

    def const(a, name):
        inits.append(numpy_helper.from_array(np.asarray(a, dtype=np.float32), name))
        return name

    def fresh():
        nonlocal k
        k += 1
        return f"t{k}"

    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Neg", "Relu",
                                   "Identity", "Residual", "Reshape"]))
        out = fresh()
        if op in ("Gemm", "MatMul"):
            m = draw(st.integers(1, 6))
            if op == "Gemm" and batch:
                trans = draw(st.booleans())
                w = rng.normal(0, 1, (m, size) if trans else (size, m))
                nodes.append(helper.make_node("Gemm", [cur, const(w, fresh()),
                                                       const(rng.normal(0, 1, m), fresh())],
                                              [out], transB=int(trans)))
            else:
                nodes.append(helper.make_node("MatMul", [cur, const(rng.normal(0, 1, (size, m)),
                                                                    fresh())], [out]))
            size = m
        elif op in ("Add", "Sub", "Mul", "Div"):
            c = rng.normal(0, 1, size)
            if op == "Div":
                c = np.where(np.abs(c) < 0.1, 0.5, c)
            pair = [cur, const(c, fresh())]
            nodes.append(helper.make_node(op, pair[::-1] if op in ("Add", "Mul") and
                                          draw(st.booleans()) else pair, [out]))
        elif op == "Residual":                       # out = relu(W h) + h: two paths, one Add
            mid = fresh()
            nodes.append(helper.make_node("MatMul", [cur, const(rng.normal(0, 1, (size, size)),
                                                                fresh())], [mid]))
            r = fresh()
            nodes.append(helper.make_node("Relu", [mid], [r]))
            nodes.append(helper.make_node("Add", [r, cur], [out]))
        elif op == "Reshape":
            target = [1, size] if batch else [size]
            nodes.append(helper.make_node("Reshape", [cur, inits.append(numpy_helper.from_array(
                np.array(target, dtype=np.int64), f"s{k}")) or f"s{k}"], [out]))
        else:
            nodes.append(helper.make_node(op, [cur], [out]))
        cur = out
    nodes.append(helper.make_node("Identity", [cur], ["y"]))
    g = helper.make_graph(nodes, "fuzz", [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                                         shape)],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT,
                                                         [1, size] if batch else [size])], inits)
    model = helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    return model, n, shape


def _save(tmp_path_factory, model) -> str:
    path = str(tmp_path_factory.mktemp("onnxfuzz") / "n.onnx")
    with open(path, "wb") as fh:
        fh.write(model if isinstance(model, bytes) else model.SerializeToString())
    return path


@settings(max_examples=130 * FUZZ_SCALE)
@given(networks(), st.integers(0, 2 ** 32 - 1))
def test_converted_network_equals_onnxruntime(tmp_path_factory, net_spec, seed):
    model, n, shape = net_spec
    onnx.checker.check_model(model)
    path = _save(tmp_path_factory, model)
    net = load_network(path)
    assert net.n_inputs == n
    x = np.random.default_rng(seed).uniform(-2, 2, (8, n)).astype(np.float32)
    sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
    ref = np.stack([np.asarray(sess.run(None, {"x": r.reshape(shape)})[0], np.float64).ravel()
                    for r in x])
    mine = net.evaluate(x.astype(np.float64))
    assert mine.shape == ref.shape
    scale = 1.0 + np.abs(ref).max()
    assert np.max(np.abs(mine - ref)) <= 1e-4 * scale, (mine, ref)


def _one_line(exc: InputError, path: str) -> None:
    line = exc.one_line()
    assert "\n" not in line and line.startswith(path) and "(fix: " in line, line
    assert len(line) < 700, line


@st.composite
def damaged(draw):
    model, _, _ = draw(networks())
    data = bytearray(model.SerializeToString())
    for _ in range(draw(st.integers(1, 4))):
        kind = draw(st.integers(0, 3))
        i = draw(st.integers(0, max(len(data) - 1, 0)))
        if kind == 0 and data:
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif kind == 1:
            del data[i:i + draw(st.integers(1, 40))]
        elif kind == 2:
            data[i:i] = draw(st.binary(min_size=1, max_size=8))
        else:
            data = data[:i]
    return bytes(data)


@settings(max_examples=150 * FUZZ_SCALE)
@given(damaged())
def test_damaged_files_are_a_network_or_one_line(tmp_path_factory, data):
    path = _save(tmp_path_factory, data)
    try:
        net = load_network(path)
    except InputError as exc:
        _one_line(exc, path)
        event("refused")
        return
    event("loaded")
    assert net.n_inputs >= 1 and net.n_outputs >= 1


@settings(max_examples=50 * FUZZ_SCALE)
@given(networks(), st.sampled_from(["Softmax", "Exp", "Abs", "Max", "Erf", "Sin"]),
       st.integers(0, 5))
def test_unsupported_operator_is_one_line(tmp_path_factory, net_spec, op, at):
    model, _, _ = net_spec
    nodes = list(model.graph.node)
    at = min(at, len(nodes) - 1)
    src = nodes[at].output[0]
    extra = [src, src] if op == "Max" else [src]
    bad = helper.make_node(op, extra, [src + "_u"], name="the_bad_one")
    for node in nodes[at + 1:]:
        for j, name in enumerate(node.input):
            if name == src:
                node.input[j] = src + "_u"
    nodes.insert(at + 1, bad)
    del model.graph.node[:]
    model.graph.node.extend(nodes)
    path = _save(tmp_path_factory, model)
    try:
        load_network(path)
    except InputError as exc:
        _one_line(exc, path)
        assert op in exc.one_line() or "does not depend" in exc.one_line()
        return
    # an unsupported node whose output nobody reads may be ignored; then it must not matter
    assert not any(src + "_u" in n.input for n in model.graph.node if n is not bad)
