"""Would the VNN-COMP tools' own readers take a benchmark's files unmodified?

The competition's tools do not share one VNN-LIB parser: alpha-beta-CROWN, nnenum, NeuralSAT and
the organisers' scoring script each carry a copy of one small regex reader, and nnenum loads
networks with its own ONNX walkers. The rules below restate what those readers accept (read from
their sources, never run here: they are not installable in this project's environment); each
names the reader it comes from. ``tests/vnngen/test_reader_conventions.py`` states them again,
independently, against the exported folders.

Property rules (statements as those readers form them: text after ``;`` dropped, lines joined
until the parentheses balance, runs of whitespace collapsed, the space after ``(`` and ``)``
removed; nnenum ``src/nnenum/vnnlib.py`` ``read_statements``, alpha-beta-CROWN
``complete_verifier/read_vnnlib.py``, NeuralSAT ``util/spec/read_vnnlib.py``, vnncomp
``SCORING/vnnlib.py``):

- P1 a statement is ``(declare-const X_i Real)`` / ``(declare-const Y_i Real)``, one comparison
  ``(assert (OP A B))``, or ``(assert (or (and (OP A B)...)...))`` with OP ``<=`` / ``>=``;
  anything else stops nnenum, alpha-beta-CROWN and the scoring script ("failed parsing line")
  and is silently skipped by NeuralSAT ("Skipped parsing line"), which then checks a different
  property;
- P2 A and B are single tokens: ``X_i`` against a number (an input bound), ``Y_i`` against a
  number, or ``Y_i`` against ``Y_j`` (``update_rv_tuple``); the number must parse with
  ``float()``; no ``*``, ``+`` or ``-`` terms;
- P3 every input is bounded from both sides in every disjunct, with a non-empty range;
- P4 at least one output comparison in every disjunct (none = an empty output property);
- P5 ``X_0..X_{n-1}`` and ``Y_0..Y_{m-1}`` are declared and match the network; NeuralSAT counts
  the variables from the first ``X_i`` / ``Y_i`` of each statement, so the largest index must be
  declared too; the file ends in ``.vnnlib`` (NeuralSAT asserts it; ``.gz`` is unpacked first).

Network rules (nnenum ``src/nnenum/onnx_network.py``: ``load_onnx_network_optimized`` walks the
chain node by node, ``load_onnx_network`` cuts it at the Relu nodes and runs the linear parts in
onnxruntime; ``Settings.ONNX_WHITELIST``):

- G1 one graph input besides the initializers, float32, every dimension fixed; one graph output;
- G2 exactly one tensor is read that is neither an initializer nor produced by a node ("multiple
  onnx network inputs"), and every tensor is read by at most one node, the input by exactly one
  ("multiple onnx nodes accept network input");
- G3 every node has one output, reads the previous node's output as its first input, and the
  last output is the graph output (a chain; SSA: every name produced once);
- G4 operators: Gemm with three inputs and only ``alpha = beta = 1.0`` / ``transB = 1``
  attributes, MatMul / Add with an initializer as second input, Relu (never first), at least one
  Relu; opset <= 13;
- G5 initializers are float32 stored as ``raw_data`` (nnenum reads ``np.frombuffer(raw_data)``).
"""
from __future__ import annotations

import gzip
import re

import numpy as np

__all__ = ["property_problems", "network_problems", "chain_outputs", "reader_statements",
           "read_property_text"]

_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_DECLARE = re.compile(r"^\(declare-const ([XY])_(\d+) Real\)$", re.ASCII)
_CMP = r"\((<=|>=) (\S+) (\S+)\)"
_SIMPLE = re.compile(r"^\(assert " + _CMP + r"\)$")
_DNF = re.compile(r"^\(assert \(or (\(and (" + _CMP + r")+\))+\)\)$")
_CMP_ALL = re.compile(r"\((<=|>=) ([^()\s]+) ([^()\s]+)\)")
_VAR = re.compile(r"^([XY])_(\d+)$", re.ASCII)
_MAX_OPSET = 13
_GEMM_ATTRS = {"alpha": 1.0, "beta": 1.0, "transB": 1}


def reader_statements(text: str) -> list[str]:
    """The statements as the readers form them (see the module docstring)."""
    out, cur, depth = [], "", 0
    for raw in text.splitlines():
        line = raw.split(";", 1)[0].strip()
        if not line:
            continue
        depth += line.count("(") - line.count(")")
        cur = f"{cur} {line}" if cur else line
        if depth == 0:
            out.append(cur)
            cur = ""
    if cur:
        out.append(cur)
    return [" ".join(s.split()).replace("( ", "(").replace(") ", ")") for s in out]


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except ValueError:
        return False
    return not _VAR.match(tok)


def _comparison(op: str, a: str, b: str, n_x: int, n_y: int) -> str | None:
    """Why (op a b) breaks P2, or None; for inputs only `X_i op number` is allowed."""
    va, vb = _VAR.match(a), _VAR.match(b)
    if va and va.group(1) == "X":
        if not _is_number(b) or int(va.group(2)) >= n_x:
            return f"input bound ({op} {a} {b}) is not `X_i op number` for a declared X_i"
        return None
    if not (va or vb):
        return f"({op} {a} {b}) names no variable"
    for tok, v in ((a, va), (b, vb)):
        if v is None and not _is_number(tok):
            return f"({op} {a} {b}): {tok!r} is neither Y_i nor a number"
        if v is not None and (v.group(1) != "Y" or int(v.group(2)) >= n_y):
            return f"({op} {a} {b}): {tok} is not a declared output"
    return None


def property_problems(text: str, n_x: int, n_y: int, name: str = "") -> list[str]:
    """Rules P1-P5 on one VNN-LIB text for a network with n_x inputs and n_y outputs."""
    probs: list[str] = []
    if name and not re.search(r"\.vnnlib(\.gz)?$", name):
        probs.append("P5 the file name must end in .vnnlib (NeuralSAT asserts it)")
    decl: dict = {"X": set(), "Y": set()}
    used: dict = {"X": set(), "Y": set()}
    top: list[tuple[str, str, str]] = []
    disjuncts: list[list[tuple[str, str, str]]] | None = None
    for st in reader_statements(text):
        m = _DECLARE.match(st)
        if m:
            decl[m.group(1)].add(int(m.group(2)))
            continue
        for kind, idx in re.findall(r"\b([XY])_(\d+)\b", st):
            used[kind].add(int(idx))
        s = _SIMPLE.match(st)
        if s:
            top.append(s.groups())
            continue
        if not _DNF.match(st):
            probs.append(f"P1 statement not of a reader's shapes: {st[:80]}")
            continue
        parts = [_CMP_ALL.findall(c) for c in st.split("(and")[1:]]
        if disjuncts is None:
            disjuncts = parts
        else:               # the readers take a product of disjunctions
            disjuncts = [a + b for a in disjuncts for b in parts]
    for kind, n in (("X", n_x), ("Y", n_y)):
        if decl[kind] != set(range(n)):
            probs.append(f"P5 declared {kind}_i are {sorted(decl[kind])[:6]}..., the network "
                         f"has {n}")
        if used[kind] and max(used[kind]) >= n:
            probs.append(f"P5 {kind}_{max(used[kind])} is used but the network has {n}")
    for op, a, b in top:
        why = _comparison(op, a, b, n_x, n_y)
        if why:
            probs.append(f"P2 {why}")
    for d, conj in enumerate(disjuncts if disjuncts is not None else [[]]):
        lo, hi, n_out = [-np.inf] * n_x, [np.inf] * n_x, 0
        for op, a, b in top + conj:
            why = _comparison(op, a, b, n_x, n_y)
            if why:
                if (op, a, b) not in top:
                    probs.append(f"P2 {why}")
                continue
            v = _VAR.match(a)
            if v and v.group(1) == "X":
                i = int(v.group(2))
                if op == "<=":
                    hi[i] = min(hi[i], float(b))
                else:
                    lo[i] = max(lo[i], float(b))
            else:
                n_out += 1
        bad = [i for i in range(n_x) if not (np.isfinite(lo[i]) and np.isfinite(hi[i])
                                             and lo[i] <= hi[i])]
        if bad:
            probs.append(f"P3 disjunct {d}: X_{bad[0]} is not bounded from both sides")
        if n_out == 0:
            probs.append(f"P4 disjunct {d} has no output comparison (an empty output property)")
    return list(dict.fromkeys(probs))


def _onnx_dims(vi) -> list:
    return [d.dim_value if d.HasField("dim_value") else None
            for d in vi.type.tensor_type.shape.dim]


def network_problems(model) -> list[str]:
    """Rules G1-G5 on one ONNX model."""
    from onnx import TensorProto, helper
    g = model.graph
    probs: list[str] = []
    inits = {t.name: t for t in g.initializer}
    for op in model.opset_import:
        if op.domain in ("", "ai.onnx") and op.version > _MAX_OPSET:
            probs.append(f"G4 opset {op.version} > {_MAX_OPSET}")
    inputs = [i for i in g.input if i.name not in inits]
    if len(inputs) != 1 or len(g.output) != 1:
        return probs + [f"G1 {len(inputs)} inputs and {len(g.output)} outputs (need one each)"]
    x = inputs[0]
    if x.type.tensor_type.elem_type != TensorProto.FLOAT:
        probs.append("G1 the input is not float32")
    if any(d is None or d < 1 for d in _onnx_dims(x)):
        probs.append(f"G1 the input shape {_onnx_dims(x)} is not fixed")
    produced = [o for n in g.node for o in n.output]
    read = [i for n in g.node for i in n.input if i]
    free = sorted({i for i in read if i not in inits and i not in produced})
    if free != [x.name]:
        probs.append(f"G2 tensors read without a producer: {free} (nnenum: 'multiple onnx "
                     "network inputs')")
    counts: dict = {}
    for n in g.node:
        for i in n.input:
            if i and i not in inits:
                counts[i] = counts.get(i, 0) + 1
    fan = sorted(k for k, v in counts.items() if v > 1)
    if fan:
        probs.append(f"G2 tensor {fan[0]!r} is read by {counts[fan[0]]} nodes")
    if len(set(produced)) != len(produced) or set(produced) & (set(inits) | {x.name}):
        probs.append("G3 a tensor name is produced twice or shadows an input (not SSA)")
    cur, n_relu = x.name, 0
    by_input = {}
    for n in g.node:
        for i in n.input[:1]:
            by_input.setdefault(i, n)
    visited = 0
    while cur != g.output[0].name:
        node = by_input.get(cur)
        if node is None:
            probs.append(f"G3 the chain stops at {cur!r} before the graph output")
            break
        visited += 1
        op, attrs = node.op_type, {a.name: helper.get_attribute_value(a) for a in node.attribute}
        if len(node.output) != 1:
            probs.append(f"G3 node {node.name or op} has {len(node.output)} outputs")
        if op == "Gemm":
            if len(node.input) != 3 or any(i not in inits for i in node.input[1:]):
                probs.append(f"G4 Gemm {node.name} needs constant weight and bias inputs")
            extra = {k: v for k, v in attrs.items() if _GEMM_ATTRS.get(k) != v}
            if extra or attrs.get("transB") != 1:
                probs.append(f"G4 Gemm {node.name} attributes {attrs} (nnenum: alpha = beta = 1,"
                             " transB = 1 only)")
        elif op in ("MatMul", "Add"):
            if len(node.input) != 2 or node.input[1] not in inits:
                probs.append(f"G4 {op} {node.name} needs an initializer as second input")
        elif op == "Relu":
            if visited == 1:
                probs.append("G4 the network starts with a Relu (nnenum needs a layer before)")
            n_relu += 1
        else:
            probs.append(f"G4 operator {op} (node {node.name}) is not Gemm/MatMul/Add/Relu")
        cur = node.output[0]
    if visited != len(g.node):
        probs.append(f"G3 {len(g.node) - visited} node(s) lie outside the input-output chain")
    if not n_relu:
        probs.append("G4 no Relu (nnenum's load_onnx_network asserts one)")
    for t in g.initializer:
        if t.data_type != TensorProto.FLOAT or not t.raw_data and int(np.prod(t.dims)) > 0:
            probs.append(f"G5 initializer {t.name} is not float32 raw_data")
            break
    return list(dict.fromkeys(probs))


def chain_outputs(model, x: np.ndarray) -> np.ndarray:
    """The chain evaluated as nnenum's optimized loader reads it (weights from ``raw_data``,
    float32 layers applied one after another), in float64; rows of x -> rows of outputs."""
    g = model.graph
    inits = {t.name: t for t in g.initializer}

    def arr(name: str) -> np.ndarray:
        t = inits[name]
        return np.frombuffer(t.raw_data, dtype="<f4").astype(np.float64).reshape(tuple(t.dims))

    by_input = {n.input[0]: n for n in g.node}
    inp = [i.name for i in g.input if i.name not in inits][0]
    h, cur = np.asarray(x, dtype=np.float64), inp
    while cur != g.output[0].name:
        node = by_input[cur]
        if node.op_type == "Gemm":
            h = h @ arr(node.input[1]).T + arr(node.input[2])
        elif node.op_type == "MatMul":
            h = h @ arr(node.input[1])
        elif node.op_type == "Add":
            h = h + arr(node.input[1])
        elif node.op_type == "Relu":
            h = np.maximum(h, 0.0)
        else:
            raise ValueError(f"operator {node.op_type} is outside the chain rules")
        cur = node.output[0]
    return h


def read_property_text(path: str) -> str:
    """Text of a plain or gzipped property file."""
    if path.endswith(".gz"):
        with gzip.open(path, "rt", encoding="utf-8") as fh:
            return fh.read()
    with open(path, encoding="utf-8") as fh:
        return fh.read()
