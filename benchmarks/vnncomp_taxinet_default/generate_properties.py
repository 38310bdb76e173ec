#!/usr/bin/env python3
"""generate_properties.py SEED: draw this benchmark's instances from the seed (VNN-COMP rule).

Standalone (Python >= 3.8, numpy and onnx only, the organisers' pins): ``python -m
vnngen.submission`` writes this file into the benchmark folder with the code of
``vnngen/_portable.py`` inlined above it, so the exporter and the folder share the code.

What one seed draws (``benchmark.json`` beside this file holds the cells, calibrated by ``python
-m vnngen.submission --calibrate``; ``network/`` the controller):

- ``n_sat`` instances whose answer is **sat**: a cell whose sampled residual bound U is broken
  at a known witness input (confirmed with onnxruntime when calibrated), and a random sub-box of
  the cell's gamma x latent box that contains the witness;
- ``n_unsat`` instances whose answer is **unsat**: a cell, its sampled U, and a random sub-box of
  the region on which the calibration proved U (unsat on a region stays unsat on a sub-box).

A *tiered* ``benchmark.json`` (one with an ``instances`` table, written by ``python -m
vnngen.tiers``) instead lists calibrated instances, each with its verdict, the built-in checker's
seconds and its tier (easy / medium / hard); a seed then draws ``n_sat`` sat and ``n_unsat``
unsat rows without replacement, split over the tiers by the table's ``mix`` shares (largest
remainder; a tier with too few rows passes its share on). A drawn row is written exactly as
calibrated (its region, U and thresholds, re-derived here and compared), so its verdict is the
calibration's: sat rows carry a witness input re-checked here, unsat rows were proved by the
checker with a margin (README.md).

Each instance is a plain chain network ``onnx/NET_K_CELL.onnx`` and a property
``vnnlib/prop_K_CELL.vnnlib`` (``vnngen._portable``: outputs Y_0 = NN(x) - w.(x - lb), Y_1 = -Y_0;
property ``Y_0 >= c0 or Y_1 >= c1``), written twice: ``1.0/`` in VNN-LIB 1.0 and ``2.0/`` in
VNN-LIB 2.0, each with its own ``onnx/``, ``vnnlib/`` and ``instances.csv`` (no header; timeouts
sum to at most 6 hours). Files of an earlier seed are removed first. The same seed gives the same
bytes; another seed other cells and regions. Every sat witness is re-checked here against the
drawn instance's thresholds in float64 (numpy), so a drawn sat instance is sat by construction.
"""
from __future__ import annotations

# ---- vnngen/_portable.py (inlined) ------------------------------------------------------------
"""The tool-portable query of one cell: a plain chain network and a `Y_i >= c` property.

Standalone on purpose (Python >= 3.8, the standard library, numpy and onnx only, the versions the
VNN-COMP organisers pin): the submission folder's ``generate_properties.py`` carries this file's
code, and ``vnngen export --form portable`` imports it, so the folder and the exporter build the
same bytes.

The network (glossary: x = network input, lb = the box's lower corner rounded down to float32,
c = x - lb >= 0 on the box, w = the model's slope in network units a_k * scale_k, rounded to
float32; NN = the controller):

    Y_0 = NN(x) - w . (x - lb),    Y_1 = -Y_0

(a controller with m outputs: Y_2j = NN_j(x) - w_j . (x - lb), Y_2j+1 = -Y_2j, one slope row
w_j per output over the same box and lb, and the property's 2m disjuncts below per output)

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


def _per_sample_dims(value_info) -> tuple:
    """The tensor's dimensions after the batch dimension (symbolic ones as None)."""
    dims = [d.dim_value if d.HasField("dim_value") and d.dim_value > 0 else None
            for d in value_info.type.tensor_type.shape.dim]
    return tuple(dims[1:])


def _const_vector(const, shape: tuple, what: str) -> np.ndarray:
    """A constant operand broadcast to the flattened per-sample tensor of ``shape``."""
    try:
        full = np.broadcast_to(const, (1,) + tuple(shape))
    except ValueError:
        raise ValueError(f"{what}: constant of shape {list(np.shape(const))} does not broadcast "
                         f"to the tensor [1, {', '.join(map(str, shape))}]") from None
    return np.array(full, dtype=const.dtype).reshape(-1)


def affine_chain(model: onnx.ModelProto) -> list:
    """The controller as a list of layers ``("affine", W (out, in), b (out,))`` and ``("relu",)``
    over the flattened input (row-major order of its per-sample dimensions).

    Reads a chain of Gemm (alpha = beta = 1, no transA), MatMul / Add / Sub with a constant
    operand, Conv whose kernel covers its whole input (no padding, stride, dilation or groups:
    the ARCH-COMP controllers' 1x1 layers on a [1, 1, 1, n] input), Relu, and shape-only
    Flatten / Identity / Reshape. The weights are copied, never multiplied together (no
    rounding): an Add or Sub of zeros is dropped (exact), of another constant it is the
    previous layer's bias when that has none, else a layer of its own with identity (or minus
    identity) weights; a Relu on the output is
    followed by an identity layer, so the chain always ends in a linear layer (one row per
    network output). ValueError names the node that does not fit.
    """
    g = model.graph
    inits = _init_map(g)
    inputs = [i for i in g.input if i.name not in inits]
    if len(inputs) != 1 or len(g.output) != 1:
        raise ValueError("the controller must have one input and one output")
    consumers: dict = {}
    for node in g.node:
        for name in node.input:
            consumers.setdefault(name, []).append(node)
    layers: list = []
    cur = inputs[0].name
    shape = _per_sample_dims(inputs[0])
    if not shape or any(d is None for d in shape):
        raise ValueError(f"input {cur!r} needs fixed dimensions after the batch dimension")
    while cur != g.output[0].name:
        nodes = consumers.get(cur, [])
        if len(nodes) != 1:
            raise ValueError(f"tensor {cur!r} feeds {len(nodes)} nodes; a chain needs one")
        node = nodes[0]
        op, a = node.op_type, _attrs(node)
        label = node.name or op
        data = [n for n in node.input if n not in inits and n != ""]
        if data != [cur]:
            raise ValueError(f"node {label} reads {data}; a chain node reads one tensor")
        width = int(np.prod(shape))
        if op == "Gemm":
            if a.get("alpha", 1.0) != 1.0 or a.get("beta", 1.0) != 1.0 or a.get("transA", 0):
                raise ValueError(f"Gemm {node.name} has alpha/beta != 1 or transA")
            w = inits[node.input[1]]
            w = w if a.get("transB", 0) else w.T
            b = inits[node.input[2]] if len(node.input) > 2 and node.input[2] else \
                np.zeros(w.shape[0], w.dtype)
            layers.append(("affine", np.array(w), np.broadcast_to(b, (w.shape[0],)).copy()))
            shape = (w.shape[0],)
        elif op == "MatMul" and node.input[1] in inits and node.input[0] == cur:
            if any(d != 1 for d in shape[:-1]):
                raise ValueError(f"MatMul {label} acts on the last axis of a "
                                 f"{list(shape)} tensor; the chain needs [1, n]")
            w = inits[node.input[1]].T
            layers.append(("affine", np.array(w), np.zeros(w.shape[0], w.dtype)))
            shape = shape[:-1] + (w.shape[0],)
        elif op in ("Add", "Sub"):
            first = node.input[0] == cur
            const = inits[node.input[1] if first else node.input[0]]
            vec = _const_vector(const, shape, f"{op} {label}")
            if op == "Sub" and first:
                vec = -vec                        # x - c = x + (-c): negation is exact
            if not np.any(vec) and (op == "Add" or first):
                pass                              # x + 0 = x exactly: no layer (the ARCH-COMP
                                                  # files' zero input_Mean)
            elif op == "Sub" and not first:       # c - x: weights -I, bias c
                layers.append(("affine", -np.eye(width, dtype=vec.dtype), vec))
            elif layers and layers[-1][0] == "affine" and not np.any(layers[-1][2]):
                layers[-1] = ("affine", layers[-1][1], vec)
            else:
                layers.append(("affine", np.eye(width, dtype=vec.dtype), vec))
        elif op == "Conv":
            w = inits[node.input[1]]
            k = tuple(w.shape[1:])
            plain = (a.get("group", 1) == 1 and not any(a.get("pads", [])) and
                     all(v == 1 for v in a.get("strides", [1])) and
                     all(v == 1 for v in a.get("dilations", [1])))
            if not plain or tuple(shape) != k:
                raise ValueError(f"Conv {label}: kernel {list(k)} on a {list(shape)} input "
                                 "(the chain reads a Conv whose kernel covers its whole input, "
                                 "without pads, strides, dilations or groups)")
            b = inits[node.input[2]] if len(node.input) > 2 and node.input[2] else \
                np.zeros(w.shape[0], w.dtype)
            layers.append(("affine", np.array(w.reshape(w.shape[0], -1)), np.array(b)))
            shape = (w.shape[0],) + (1,) * (len(k) - 1)
        elif op == "Relu":
            layers.append(("relu",))
        elif op in ("Flatten", "Identity", "Reshape"):
            shape = shape if op == "Identity" else (width,)   # row-major order is kept
        else:
            raise ValueError(f"node {label} ({op}) is not part of a Gemm/Relu chain")
        if len(node.output) != 1:
            raise ValueError(f"node {label} has {len(node.output)} outputs")
        cur = node.output[0]
    aff = [la for la in layers if la[0] == "affine"]
    if not aff:
        raise ValueError("the controller has no linear layer")
    if layers[-1][0] == "relu":                   # a Relu on the output: pass it on exactly
        m, dt = aff[-1][1].shape[0], aff[-1][1].dtype
        layers.append(("affine", np.eye(m, dtype=dt), np.zeros(m, dt)))
        aff = [la for la in layers if la[0] == "affine"]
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
    """The chain network Y = [NN(x) - w.(x - lb), -(NN(x) - w.(x - lb))] (see the module doc);
    with m outputs ``w32`` has one row per output and Y_2j, Y_2j+1 are output j's pair."""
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
    the last Gemm gives [NN_j - w_j.carry, w_j.carry - NN_j] for each output j (``w`` one row
    per output, or a vector for a one-output controller)."""
    dtype = layers[-1][1].dtype
    elem = TensorProto.FLOAT if dtype == np.float32 else TensorProto.DOUBLE
    rows = np.atleast_2d(np.asarray(w, dtype=dtype))
    n_out = rows.shape[0]
    if layers[-1][1].shape[0] != n_out:
        raise ValueError(f"the controller has {layers[-1][1].shape[0]} outputs, the slope "
                         f"{n_out} rows")
    n = rows.shape[1]
    if lb is None:
        carry_in = np.concatenate([np.eye(n), -np.eye(n)]).astype(dtype)
        carry_bias = np.zeros(2 * n, dtype)
        w_carry = np.concatenate([rows, -rows], axis=1)
    else:
        carry_in, carry_bias, w_carry = np.eye(n, dtype=dtype), -np.asarray(lb, dtype), rows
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
            # rows per output j: the controller's row j and -w_j on the carry; then negated
            big = np.zeros((2 * n_out, m_in + m), dtype)
            bias = np.zeros(2 * n_out, dtype)
            for j in range(n_out):
                big[2 * j, :m_in], big[2 * j, m_in:] = wl[j], -w_carry[j]
                big[2 * j + 1] = -big[2 * j]
                bias[2 * j], bias[2 * j + 1] = bl[j], -bl[j]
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
    y = helper.make_tensor_value_info(OUTPUT_NAME, elem, [1, 2 * n_out])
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


def cell_numbers(slope, intercept, u_bounds, state_box, latent_box, state_scale) -> dict:
    """:func:`portable_numbers` of a cell model: one output (``slope`` [n], ``intercept`` b,
    ``u_bounds`` [lo, hi]) as it is, or m outputs (``slope`` [[n] x m], ``intercept`` [m],
    ``u_bounds`` [[lo, hi] x m]) row by row: then ``w32``, ``c0``, ``c1``, ``margin`` and
    ``offset`` are lists with one entry per output (``box`` and ``lb32`` are the region's, shared
    by every row), the form :func:`portable_model` and :func:`vnnlib_text` take."""
    if not (len(slope) and isinstance(slope[0], (list, tuple, np.ndarray))):
        return portable_numbers(slope, intercept, u_bounds, state_box, latent_box, state_scale)
    rows = [portable_numbers(a, b, u, state_box, latent_box, state_scale)
            for a, b, u in zip(slope, intercept, u_bounds)]
    out = dict(rows[0])
    for key in ("w32", "c0", "c1", "margin", "offset"):
        out[key] = [r[key] for r in rows]
    return out


def vnnlib_text(box, c0, c1, comments=(), version: str = "1.0") -> str:
    """The property in VNN-LIB 1.0 (``X_i``/``Y_i`` constants) or 2.0 (tensors ``X[i]``):
    ``Y_0 >= c0 or Y_1 >= c1``; with sequences c0, c1 (one per network output j) the 2m
    disjuncts ``Y_2j >= c0[j] or Y_2j+1 >= c1[j]``."""
    lines = [f"; {c}" for c in comments]
    n = len(box)
    pairs = list(zip(c0, c1)) if isinstance(c0, (list, tuple)) else [(c0, c1)]
    n_y = 2 * len(pairs)
    if version == "1.0":
        lines += [""] + [f"(declare-const X_{i} Real)" for i in range(n)]
        lines += [""] + [f"(declare-const Y_{j} Real)" for j in range(n_y)]
        lines += ["", "; Input box:"]
        xs, ys = [f"X_{i}" for i in range(n)], [f"Y_{j}" for j in range(n_y)]
    else:
        # 'real' in lowercase: the reference parser (vnnlib 1.0.2) types 'Real' as Unknown
        lines += ["", "(vnnlib-version <2.0>)", "", "(declare-network N",
                  f"    (declare-input X real [{n}])", f"    (declare-output Y real [{n_y}])",
                  ")", "", "; Input box:"]
        xs, ys = [f"X[{i}]" for i in range(n)], [f"Y[{j}]" for j in range(n_y)]
    for i, (lo, hi) in enumerate(box):
        lines += [f"(assert (<= {xs[i]} {format_number(hi)}))",
                  f"(assert (>= {xs[i]} {format_number(lo)}))"]
    lines += ["", "; Violation (the cell's model is unsound):", "(assert (or"]
    for j, (a, b) in enumerate(pairs):
        lines += [f"    (and (>= {ys[2 * j]} {format_number(a)}))",
                  f"    (and (>= {ys[2 * j + 1]} {format_number(b)}))"]
    lines += ["))", ""]
    return "\n".join(lines)

# ---- vnngen/_submission_generator.py --------------------------------------------------------

import json
import os
import sys

import numpy as np
import onnx


BUDGET_S = 6 * 3600.0
CONFIG = "benchmark.json"
VERSIONS = ("1.0", "2.0")


def _sub_box(rng, outer, inner=None, min_frac: float = 0.3) -> list:
    """A random box inside ``outer`` (rows lo, hi) of at least ``min_frac`` of each width that
    contains the point ``inner`` when given."""
    out = []
    for k, (lo, hi) in enumerate(outer):
        lo, hi = float(lo), float(hi)
        width = (hi - lo) * float(rng.uniform(min_frac, 1.0))
        a, b = lo, hi - width
        if inner is not None:
            p = float(inner[k])
            a, b = max(a, p - width), min(b, p)
        start = float(rng.uniform(a, b)) if b > a else a
        out.append([start, min(start + width, hi)])
    return out


def chain_forward64(layers, x) -> np.ndarray:
    """NN(x), every output, in float64 arithmetic on the file's float32 weights."""
    h = np.asarray(x, dtype=np.float64)
    for la in layers:
        if la[0] == "relu":
            h = np.maximum(h, 0.0)
        else:
            h = la[1].astype(np.float64) @ h + la[2].astype(np.float64)
    return h


def _quotas(n: int, shares: dict, available: dict) -> dict:
    """``n`` split over the tiers by ``shares`` (largest remainder), each at most its
    ``available`` count; what a tier cannot take goes to the others in share order."""
    names = sorted(shares, key=lambda t: (-shares[t], t))
    total = sum(shares[t] for t in names) or 1.0
    raw = {t: n * shares[t] / total for t in names}
    q = {t: int(raw[t]) for t in names}
    for t in sorted(names, key=lambda t: (-(raw[t] - q[t]), names.index(t)))[:n - sum(q.values())]:
        q[t] += 1
    for t in names:
        q[t] = min(q[t], available.get(t, 0))
    left = n - sum(q.values())
    for t in names + sorted(set(available) - set(names)):
        take = min(left, available.get(t, 0) - q.get(t, 0))
        q[t] = q.get(t, 0) + take
        left -= take
    if left:
        raise ValueError(f"benchmark.json has too few calibrated instances ({n} asked)")
    return q


def draw_tiered(config: dict, seed: int) -> list:
    """The seed's instances from a tiered table (see the module docstring)."""
    rng = np.random.default_rng(int(seed))
    cells = {c["id"]: c for c in config["cells"]}
    lat_full = [list(r) for r in zip(config["latent_low"], config["latent_high"])]
    picked = []
    for kind in ("sat", "unsat"):
        rows = [r for r in config["instances"] if r["kind"] == kind]
        tiers = sorted({r["tier"] for r in rows})
        avail = {t: sum(1 for r in rows if r["tier"] == t) for t in tiers}
        q = _quotas(int(config["n_" + kind]), config["mix"][kind], avail)
        for t in sorted(q):
            pool = [r for r in rows if r["tier"] == t]
            for j in sorted(rng.choice(len(pool), size=q[t], replace=False).tolist()):
                picked.append(pool[int(j)])
    out = []
    for k, j in enumerate(rng.permutation(len(picked))):
        r = picked[int(j)]
        cell = dict(cells[r["cell"]], U=r["U"])
        inst = {"k": k, "kind": r["kind"], "tier": r["tier"], "cell": cell, "row": r,
                "latent_box": [list(b) for b in r.get("latent_box", lat_full)],
                "state_box": [list(b) for b in r["state_box"]]}
        if r["kind"] == "sat":
            inst["witness_x"] = r["witness_x"]
        out.append(inst)
    return out


def draw(config: dict, seed: int) -> list:
    """The seed's instances: dicts with kind, cell, state box, latent box (deterministic)."""
    if config.get("instances") is not None:
        return draw_tiered(config, seed)
    rng = np.random.default_rng(int(seed))
    cells = config["cells"]
    sat = [c for c in cells if c.get("witness") is not None]
    unsat = [c for c in cells if c.get("proven_box") is not None]
    if (config["n_sat"] and not sat) or (config["n_unsat"] and not unsat):
        raise ValueError("benchmark.json has no calibrated cells for the asked mix")
    lat_full = list(zip(config["latent_low"], config["latent_high"]))
    kinds = ["sat"] * int(config["n_sat"]) + ["unsat"] * int(config["n_unsat"])
    order = rng.permutation(len(kinds))
    out = []
    for k, j in enumerate(order):
        kind = kinds[int(j)]
        pool = sat if kind == "sat" else unsat
        c = pool[int(rng.integers(len(pool)))]
        if kind == "sat":
            wit = c["witness"]
            lat = _sub_box(rng, lat_full, wit["latent"])
            sta = _sub_box(rng, c["gamma"], wit["state"])
        else:
            lat = _sub_box(rng, lat_full)
            sta = _sub_box(rng, c["proven_box"])
        out.append({"k": k, "kind": kind, "cell": c, "latent_box": lat, "state_box": sta})
    return out


def build_instance(inst: dict, config: dict, layers) -> dict:
    """Numbers, network and the sat re-check of one drawn instance."""
    c = inst["cell"]
    num = cell_numbers(c["slope"], c["intercept"], c["U"], inst["state_box"],
                       inst["latent_box"], config["state_scale"])
    row = inst.get("row")
    if row is not None and (num["c0"] != row["c0"] or num["c1"] != row["c1"]):
        raise ValueError(f"instance {inst['k']} ({c['id']}) is not the calibrated one "
                         "(thresholds differ); recalibrate")
    if inst["kind"] == "sat":
        if "witness_x" in inst:
            x = np.asarray(inst["witness_x"], np.float64)
        else:
            wit = c["witness"]
            scale = np.asarray(config["state_scale"], dtype=np.float64)
            x = np.concatenate([np.asarray(wit["latent"], np.float64),
                                np.asarray(wit["state"], np.float64) / scale])
        x = x.astype(np.float32).astype(np.float64)
        box = np.asarray(num["box"])
        x = np.clip(x, box[:, 0], box[:, 1])
        many = isinstance(num["c0"], list)            # one threshold pair per output
        rows = zip(num["w32"], num["c0"], num["c1"]) if many else \
            [(num["w32"], num["c0"], num["c1"])]
        nn = chain_forward64(layers, x)
        slack = -np.inf
        for j, (w, c0, c1) in enumerate(rows):
            y0 = float(nn[j]) - float(np.dot(np.asarray(w), x - np.asarray(num["lb32"])))
            slack = max(slack, y0 - c0, -y0 - c1)
        if not slack > 1e-4:
            raise ValueError(f"witness of {c['id']} does not break the drawn instance "
                             f"(slack {slack:.3g}); recalibrate")
        num["witness_x"] = x.tolist()
    return num


def _clear(folder: str) -> None:
    """Remove the generated files of an earlier seed (only .onnx / .vnnlib / instances.csv)."""
    for sub, ext in (("onnx", ".onnx"), ("vnnlib", ".vnnlib")):
        d = os.path.join(folder, sub)
        if os.path.isdir(d):
            for name in os.listdir(d):
                if name.endswith(ext):
                    os.remove(os.path.join(d, name))
        else:
            os.makedirs(d)


def _write(path: str, data: bytes) -> None:
    tmp = path + ".tmp"
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def generate(folder: str, seed: int) -> list:
    """Write 1.0/ and 2.0/ for ``seed``; returns the drawn instances with their file names."""
    with open(os.path.join(folder, CONFIG), encoding="utf-8") as fh:
        config = json.load(fh)
    model = onnx.load(os.path.join(folder, config["network"]))
    layers = affine_chain(model)
    stem = config["name"]
    timeout = float(config["timeout_s"])
    insts = draw(config, seed)
    if timeout * len(insts) > BUDGET_S:
        raise ValueError(f"{len(insts)} x {timeout:g} s exceeds the 6 h budget")
    for v in VERSIONS:
        _clear(os.path.join(folder, v))
    rows = []
    for inst in insts:
        c, k = inst["cell"], inst["k"]
        num = build_instance(inst, config, layers)
        many = isinstance(num["c0"], list)
        pair = ("Y_2j = NN_j(x) - w_j.(x - lb), Y_2j+1 = -Y_2j for each output j" if many else
                "Y_0 = NN(x) - w.(x - lb), Y_1 = -Y_0")
        net = portable_model(layers, num["lb32"], num["w32"], doc=f"{stem} instance {k}: {pair}")
        onnx_rel = f"onnx/{stem}_{k:03d}_{c['id']}.onnx"
        prop_rel = f"vnnlib/prop_{k:03d}_{c['id']}.vnnlib"
        tier = f" ({inst['tier']} for the built-in checker)" if "tier" in inst else ""
        notes = [f"{stem} instance {k} (seed {seed}): {c['id']}, expected {inst['kind']}{tier}",
                 "state box " + ", ".join(f"[{format_number(a)}, {format_number(b)}]"
                                          for a, b in inst["state_box"]),
                 f"model: phi = a.s + b + u, a = {c['slope']}, b = {c['intercept']!r}, "
                 f"u in {c['U']}" + (" (one row per output j)" if many else ""),
                 ("sat = the model is unsound on the region: NN_j(x) - a_j.s - b_j leaves U_j "
                  "for some output j; " if many else
                  "sat = the model is unsound on the region: NN(x) - a.s - b leaves U; ")
                 + pair + " (see README.md)"]
        data = net.SerializeToString()
        for v in VERSIONS:
            _write(os.path.join(folder, v, onnx_rel), data)
            text = vnnlib_text(num["box"], num["c0"], num["c1"], notes, v)
            _write(os.path.join(folder, v, prop_rel), text.encode("utf-8"))
        rows.append((onnx_rel, prop_rel, timeout))
        inst.update(onnx=onnx_rel, vnnlib=prop_rel, numbers=num)
    body = "".join(f"{a},{b},{t:g}\n" for a, b, t in rows).encode("utf-8")
    for v in VERSIONS:
        _write(os.path.join(folder, v, "instances.csv"), body)
    return insts


def main(argv=None) -> int:
    """Entry point: ``python generate_properties.py SEED``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not args[0].isdigit():
        print("usage: python generate_properties.py SEED   (SEED: an integer >= 0)",
              file=sys.stderr)
        return 2
    folder = os.path.dirname(os.path.abspath(__file__))
    insts = generate(folder, int(args[0]))
    n_sat = sum(1 for i in insts if i["kind"] == "sat")
    print(f"{folder}: {len(insts)} instances ({n_sat} sat, {len(insts) - n_sat} unsat by "
          f"construction) in 1.0/ and 2.0/")
    return 0


if __name__ == "__main__":
    sys.exit(main())
