#!/usr/bin/env python3
"""The tool-portable query of one cell: a plain chain network and a `Y_i >= c` property.

Standalone on purpose (Python >= 3.8, the standard library, numpy and onnx only, the versions the
VNN-COMP organisers pin): the submission folder's ``generate_properties.py`` carries this file's
code, and ``vnngen export --form portable`` imports it, so the folder and the exporter build the
same bytes.

The network (glossary: x = network input, lb = the box's lower corner rounded down to float32,
c = x - lb >= 0 on the box, w = the model's slope in network units a_k * scale_k, rounded to
float32; NN = the controller):

    Y_0 = NN(x) - w . (x - lb),    Y_1 = -Y_0

built as one chain of Gemm and Relu nodes: the first Gemm computes the controller's first layer
and, in extra rows with identity weights and bias -lb, the carry c; every later layer passes c on
with an identity block (Relu leaves c alone because c >= 0 on the box); the last Gemm holds the
controller's output row and -w (and their negation for Y_1). So the input tensor feeds exactly one
node, every tensor has one producer and one consumer, and every weight is either a weight of the
original file, 0, 1, -1 or w: in exact arithmetic the chain computes the formula above exactly,
for every x >= lb (so on the whole box).

The property (sat = the cell's model phi ~= a.s + b + u, u in [U_lo, U_hi], is unsound):

    (assert (or (and (>= Y_0 c0)) (and (>= Y_1 c1))))

Why it is never easier than the true query "NN(x) - W.x > U_hi + b or < U_lo + b for some x in
D" (W = a * scale exactly; D = the region's state box / scale x the latent box):

- the input box contains D: state ends are divided by the scale in exact rationals and rounded
  outward to float64; latent ends are the given float64 values;
- NN - W.x = Y_0 + (w - W).c - W.lb, so NN - W.x >= U_hi + b implies
  Y_0 >= U_hi + b + W.lb - sum_k |w_k - W_k| * max(c_k) = C0, and NN - W.x <= U_lo + b implies
  Y_1 >= -(U_lo + b + W.lb + sum_k |w_k - W_k| * max(c_k)) = C1;
- C0 and C1 are computed in exact rationals (``fractions.Fraction``) and rounded *down* to
  float64 (a smaller threshold is a larger violation set); numbers are printed with the shortest
  decimal that reads back as exactly that float64;
- ``>=`` includes the boundary: a superset of the strict violation.

The float32 evaluation of the chain (what onnxruntime computes) adds, beyond the original
network's own float32 rounding, the rounding of the carry rows (x - lb, then the identity passes
and the final dot product), a few float32 ulps of |x| and |w.c|; verifiers that reason in exact
arithmetic over the file's weights do not see it, and a counterexample is checked by the
organisers with onnxruntime at a 1e-4 tolerance.
"""
from __future__ import annotations

from fractions import Fraction

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

OPSET = 13
IR_VERSION = 8
INPUT_NAME = "input"
OUTPUT_NAME = "output"


# ------------------------------------------------------------------ exact rounding

def down64(q: Fraction) -> float:
    """Largest float64 <= q."""
    f = float(q)
    if Fraction(f) > q:
        f = float(np.nextafter(f, -np.inf))
    return f


def up64(q: Fraction) -> float:
    """Smallest float64 >= q."""
    f = float(q)
    if Fraction(f) < q:
        f = float(np.nextafter(f, np.inf))
    return f


def down32(q: Fraction) -> float:
    """Largest float32 <= q (as a Python float, which holds it exactly)."""
    f = np.float32(float(q))
    if Fraction(float(f)) > q:
        f = np.nextafter(f, np.float32(-np.inf))
    return float(f)


def near32(q: Fraction) -> float:
    """A float32 next to q (nearest up to the double rounding via float64; exactness not needed:
    the margin uses the true difference)."""
    return float(np.float32(float(q)))


def format_number(v: float) -> str:
    """Shortest positional decimal that reads back as exactly this float64 (no exponent: the
    VNN-LIB 2.0 grammar's Number token has none)."""
    return np.format_float_positional(float(v), unique=True, trim="0")


# ------------------------------------------------------------------ reading the controller

def _init_map(graph) -> dict:
    return {t.name: numpy_helper.to_array(t) for t in graph.initializer}


def _attrs(node) -> dict:
    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def affine_chain(model: onnx.ModelProto) -> list:
    """The controller as a list of layers ``("affine", W (out, in), b (out,))`` and ``("relu",)``.

    Reads a chain of Gemm (alpha = beta = 1, no transA), MatMul / Add with a constant operand,
    Relu, and shape-only Flatten / Identity / Reshape of a [1, n] tensor; the weights are copied,
    never multiplied together (no rounding). ValueError names the node that does not fit.
    """
    g = model.graph
    inits = _init_map(g)
    inputs = [i.name for i in g.input if i.name not in inits]
    if len(inputs) != 1 or len(g.output) != 1:
        raise ValueError("the controller must have one input and one output")
    consumers: dict = {}
    for node in g.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    layers: list = []
    cur = inputs[0]
    while cur != g.output[0].name:
        nodes = consumers.get(cur, [])
        if len(nodes) != 1:
            raise ValueError(f"tensor {cur!r} feeds {len(nodes)} nodes; a chain needs one")
        node = nodes[0]
        op, a = node.op_type, _attrs(node)
        data = [n for n in node.input if n not in inits and n != ""]
        if data != [cur]:
            raise ValueError(f"node {node.name or op} reads {data}; a chain node reads one tensor")
        if op == "Gemm":
            if a.get("alpha", 1.0) != 1.0 or a.get("beta", 1.0) != 1.0 or a.get("transA", 0):
                raise ValueError(f"Gemm {node.name} has alpha/beta != 1 or transA")
            w = inits[node.input[1]]
            w = w if a.get("transB", 0) else w.T
            b = inits[node.input[2]] if len(node.input) > 2 and node.input[2] else \
                np.zeros(w.shape[0], w.dtype)
            layers.append(("affine", np.array(w), np.broadcast_to(b, (w.shape[0],)).copy()))
        elif op == "MatMul" and node.input[1] in inits:
            w = inits[node.input[1]].T
            layers.append(("affine", np.array(w), np.zeros(w.shape[0], w.dtype)))
        elif op == "Add" and layers and layers[-1][0] == "affine" and not np.any(layers[-1][2]):
            const = inits[node.input[1] if node.input[0] == cur else node.input[0]]
            w = layers[-1][1]
            layers[-1] = ("affine", w, np.broadcast_to(const, (1, w.shape[0]))[0].copy())
        elif op == "Relu":
            layers.append(("relu",))
        elif op in ("Flatten", "Identity", "Reshape"):
            pass            # the tensors are [1, n] throughout; checked by the output shape below
        else:
            raise ValueError(f"node {node.name or op} ({op}) is not part of a Gemm/Relu chain")
        if len(node.output) != 1:
            raise ValueError(f"node {node.name or op} has {len(node.output)} outputs")
        cur = node.output[0]
    aff = [la for la in layers if la[0] == "affine"]
    if not aff or aff[-1][1].shape[0] != 1 or layers[-1][0] != "affine":
        raise ValueError("the controller must end in a linear layer with one output")
    if len({la[1].dtype for la in aff}) != 1:
        raise ValueError("the controller mixes float types")
    return layers


# ------------------------------------------------------------------ the chain network

def _gemm(graph_nodes, inits, name, prev, w, b):
    """Append Gemm(prev, W, b) with transB = 1 (the form every reader takes)."""
    inits.append(numpy_helper.from_array(np.ascontiguousarray(w), name + "_W"))
    inits.append(numpy_helper.from_array(np.ascontiguousarray(b), name + "_B"))
    graph_nodes.append(helper.make_node("Gemm", [prev, name + "_W", name + "_B"], [name],
                                        name=name, transB=1))
    return name


def portable_model(layers: list, lb32, w32, doc: str = "") -> onnx.ModelProto:
    """The chain network Y = [NN(x) - w.(x - lb), -(NN(x) - w.(x - lb))] (see the module doc)."""
    if layers[-1][1].dtype != np.float32:
        raise ValueError("the portable form needs float32 weights (nnenum reads float32 only)")
    return chain_model(layers, w32, lb32, doc)


def split_model(layers: list, w, doc: str = "") -> onnx.ModelProto:
    """The chain Y = [NN(x) - w.x, w.x - NN(x)] for every x: the carry is the pair
    (relu(x), relu(-x)), which the ReLUs pass unchanged and x = relu(x) - relu(-x) recovers
    exactly (the ``percell`` form as a plain chain; weights in the controller's float type)."""
    return chain_model(layers, w, None, doc)


def chain_model(layers: list, w, lb=None, doc: str = "") -> onnx.ModelProto:
    """A Gemm/Relu chain carrying the input past the controller's layers: as x - lb (``lb``
    given; exact for x >= lb) or as the pair (relu(x), relu(-x)) (``lb`` None; exact for all x);
    the last Gemm gives [NN - w.carry, w.carry - NN]."""
    dtype = layers[-1][1].dtype
    elem = TensorProto.FLOAT if dtype == np.float32 else TensorProto.DOUBLE
    w = np.asarray(w, dtype=dtype)
    n = w.shape[0]
    if lb is None:
        carry_in = np.concatenate([np.eye(n), -np.eye(n)]).astype(dtype)
        carry_bias = np.zeros(2 * n, dtype)
        w_carry = np.concatenate([w, -w])
    else:
        carry_in, carry_bias, w_carry = np.eye(n, dtype=dtype), -np.asarray(lb, dtype), w
    m = carry_in.shape[0]
    n_aff = sum(1 for la in layers if la[0] == "affine")
    if n_aff < 2:
        raise ValueError("the controller has no hidden layer; use the percell form")
    nodes: list = []
    inits: list = []
    prev, k_aff, k_relu = INPUT_NAME, 0, 0
    for la in layers:
        if la[0] == "relu":
            name = f"relu_{k_relu}"
            nodes.append(helper.make_node("Relu", [prev], [name], name=name))
            prev, k_relu = name, k_relu + 1
            continue
        wl, bl = la[1], la[2]
        m_out, m_in = wl.shape
        first, last = k_aff == 0, k_aff == n_aff - 1
        if last:
            # rows: the controller's output row and -w on the carry; then the same negated
            big = np.zeros((2, m_in + m), dtype)
            big[0, :m_in], big[0, m_in:] = wl[0], -w_carry
            big[1] = -big[0]
            bias = np.array([bl[0], -bl[0]], dtype)
            name = OUTPUT_NAME
        else:
            big = np.zeros((m_out + m, m_in if first else m_in + m), dtype)
            big[:m_out, :m_in] = wl
            big[m_out:, (0 if first else m_in):] = carry_in if first else np.eye(m, dtype=dtype)
            bias = np.concatenate([bl, carry_bias if first else np.zeros(m, dtype)])
            name = f"gemm_{k_aff}"
        prev = _gemm(nodes, inits, name, prev, big, bias)
        k_aff += 1
    x = helper.make_tensor_value_info(INPUT_NAME, elem, [1, n])
    y = helper.make_tensor_value_info(OUTPUT_NAME, elem, [1, 2])
    graph = helper.make_graph(nodes, "portable_chain", [x], [y], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                              producer_name="vnngen", doc_string=doc)
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    return model


# ------------------------------------------------------------------ the property's numbers

def portable_numbers(slope, intercept, u_bounds, state_box, latent_box, state_scale) -> dict:
    """Input box, lb, w and the thresholds c0, c1 of one region's query (see the module doc).

    ``state_box`` (n_s, 2) is in state units, ``latent_box`` (n_z, 2) in network units; the
    network input is [latents, state / scale]. All arithmetic on the thresholds is exact.
    """
    lat = [(float(lo), float(hi)) for lo, hi in latent_box]
    sta = []
    for (lo, hi), s in zip(state_box, state_scale):
        sta.append((down64(Fraction(float(lo)) / Fraction(float(s))),
                    up64(Fraction(float(hi)) / Fraction(float(s)))))
    box = lat + sta
    n_z = len(lat)
    w_exact = [Fraction(0)] * n_z + [Fraction(float(a)) * Fraction(float(s))
                                     for a, s in zip(slope, state_scale)]
    w32 = [0.0 if q == 0 else near32(q) for q in w_exact]
    lb32 = [down32(Fraction(lo)) for lo, _ in box]
    offset = sum((wq * Fraction(lb) for wq, lb in zip(w_exact, lb32)), Fraction(0))
    margin = sum((abs(Fraction(wu) - wq) * (Fraction(hi) - Fraction(lb))
                  for wu, wq, lb, (_, hi) in zip(w32, w_exact, lb32, box)), Fraction(0))
    b = Fraction(float(intercept))
    u_lo, u_hi = Fraction(float(u_bounds[0])), Fraction(float(u_bounds[1]))
    c0 = down64(u_hi + b + offset - margin)
    c1 = down64(-(u_lo + b + offset + margin))
    return {"box": box, "lb32": lb32, "w32": w32, "c0": c0, "c1": c1,
            "margin": float(margin), "offset": float(offset)}


def vnnlib_text(box, c0: float, c1: float, comments=(), version: str = "1.0") -> str:
    """The property in VNN-LIB 1.0 (``X_i``/``Y_i`` constants) or 2.0 (tensors ``X[i]``)."""
    lines = [f"; {c}" for c in comments]
    n = len(box)
    if version == "1.0":
        lines += [""] + [f"(declare-const X_{i} Real)" for i in range(n)]
        lines += [""] + [f"(declare-const Y_{j} Real)" for j in range(2)] + ["", "; Input box:"]
        xs, ys = [f"X_{i}" for i in range(n)], ["Y_0", "Y_1"]
    else:
        # 'real' in lowercase: the reference parser (vnnlib 1.0.2) types 'Real' as Unknown
        lines += ["", "(vnnlib-version <2.0>)", "", "(declare-network N",
                  f"    (declare-input X real [{n}])", "    (declare-output Y real [2])", ")",
                  "", "; Input box:"]
        xs, ys = [f"X[{i}]" for i in range(n)], ["Y[0]", "Y[1]"]
    for i, (lo, hi) in enumerate(box):
        lines += [f"(assert (<= {xs[i]} {format_number(hi)}))",
                  f"(assert (>= {xs[i]} {format_number(lo)}))"]
    lines += ["", "; Violation (the cell's model is unsound):", "(assert (or",
              f"    (and (>= {ys[0]} {format_number(c0)}))",
              f"    (and (>= {ys[1]} {format_number(c1)}))", "))", ""]
    return "\n".join(lines)
