"""ONNX file -> a small DAG of affine and ReLU nodes (the verifier's and the pipeline's network).

Every supported ONNX operator except Relu is affine in its non-constant inputs (Gemm, MatMul,
Add, Sub, Mul/Div by constants, Neg, Flatten, Reshape, Concat, Slice, Split, Gather of constant
indices, Identity, Dropout, Unsqueeze, Squeeze, Transpose). We never re-implement their
semantics: each node is run by ONNX's own reference evaluator (``onnx.reference``) at the file's
opset, on the zero vector and on the unit vectors of each non-constant input, which yields its
exact affine map ``y = c + Σ M_k x_k`` (float64; for an affine map this probing is exact up to
float64 rounding of the products with 0/1, i.e. exact). Chains of affine nodes are composed
symbolically, so the result has one :class:`Affine` node before each ReLU layer and one at the
output; skip connections become an affine node with several parents.

Glossary: node 0 is the input; per-sample vectors are flattened in C order; ``batch`` = whether
the file's tensors carry a leading batch dimension (it is stripped, any size accepted).
"""
from __future__ import annotations

import gzip
import os
from dataclasses import dataclass, field

from typing import TYPE_CHECKING

import numpy as np

from checker.errors import InputError, os_error_input, token

if TYPE_CHECKING:                # onnx is imported where a file is converted: `import onnx`
    import onnx                  # costs ~0.9 s, and a cached Network (checker.vnncomp.cache)
    from onnx.reference import ReferenceEvaluator   # needs only these dataclasses

__all__ = ["Affine", "Relu", "Network", "load_network", "AFFINE_OPS"]

AFFINE_OPS = frozenset({
    "Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Neg", "Flatten", "Reshape", "Concat", "Slice",
    "Split", "Gather", "Identity", "Dropout", "Unsqueeze", "Squeeze", "Transpose",
})
# Ops whose output may be computed only when every input is a constant (shape plumbing).
_CONST_ONLY_OPS = frozenset({"Shape", "Cast", "ConstantOfShape", "Range", "Equal", "Where"})
# Which inputs of an op may be non-constant while the op stays affine.
_VAR_SLOTS: dict[str, tuple[int, ...] | None] = {
    "Gemm": (0,), "MatMul": (0, 1), "Add": None, "Sub": None, "Mul": (0, 1), "Div": (0,),
    "Neg": (0,), "Flatten": (0,), "Reshape": (0,), "Concat": None, "Slice": (0,), "Split": (0,),
    "Gather": (0,), "Identity": (0,), "Dropout": (0,), "Unsqueeze": (0,), "Squeeze": (0,),
    "Transpose": (0,),
}


@dataclass
class Affine:
    """y = bias + Σ_k weights[k] @ x[parents[k]]; weights[k] has shape (out, size of parent)."""

    parents: list[int]
    weights: list[np.ndarray]
    bias: np.ndarray

    @property
    def size(self) -> int:
        """Output size."""
        return int(self.bias.shape[0])


@dataclass
class Relu:
    """y = max(x[parent], 0)."""

    parent: int
    size: int


@dataclass
class Network:
    """A DAG of :class:`Affine` and :class:`Relu` nodes; node 0 is the input (``n_inputs``)."""

    n_inputs: int
    nodes: list[Affine | Relu | None]
    input_name: str
    output_name: str
    input_shape: tuple[int, ...]
    output_shape: tuple[int, ...]
    path: str = ""
    _torch_cache: dict = field(default_factory=dict, repr=False)

    @property
    def n_outputs(self) -> int:
        """Size of the output vector."""
        last = self.nodes[-1]
        return last.size if last is not None else self.n_inputs

    @property
    def output_node(self) -> int:
        """Index of the output node (the last one)."""
        return len(self.nodes) - 1

    def relu_nodes(self) -> list[int]:
        """Indices of the ReLU nodes in order."""
        return [i for i, n in enumerate(self.nodes) if isinstance(n, Relu)]

    def evaluate(self, x: np.ndarray) -> np.ndarray:
        """Batched forward pass in numpy float64: x (N, n_inputs) -> (N, n_outputs)."""
        return self.evaluate_all(x)[-1]

    def evaluate_all(self, x: np.ndarray) -> list[np.ndarray]:
        """Batched float64 forward pass keeping every node's value (index = node id)."""
        x = np.asarray(x, dtype=np.float64)
        vals: list[np.ndarray] = [x]
        for node in self.nodes[1:]:
            if isinstance(node, Relu):
                vals.append(np.maximum(vals[node.parent], 0.0))
            else:
                out = np.broadcast_to(node.bias, (x.shape[0], node.size)).copy()
                for p, w in zip(node.parents, node.weights):
                    out += vals[p] @ w.T
                vals.append(out)
        return vals

    def torch_forward(self, x, dtype=None):
        """Batched forward pass in torch (float32 by default, the precision of inference)."""
        import torch  # local: reach.sets and the pure-numpy users need not import torch

        dtype = dtype or torch.float32
        key = (dtype, str(x.device))
        if key not in self._torch_cache:
            self._torch_cache[key] = [
                None if not isinstance(n, Affine) else
                ([torch.as_tensor(w.T, dtype=dtype, device=x.device) for w in n.weights],
                 torch.as_tensor(n.bias, dtype=dtype, device=x.device))
                for n in self.nodes]
        params = self._torch_cache[key]
        vals = [x.to(dtype)]
        for node, prm in zip(self.nodes[1:], params[1:]):
            if isinstance(node, Relu):
                vals.append(torch.relu(vals[node.parent]))
            else:
                ws, b = prm
                out = b.expand(x.shape[0], -1)
                for p, wt in zip(node.parents, ws):
                    out = out + vals[p] @ wt
                vals.append(out)
        return vals[-1]


# --------------------------------------------------------------------------------------------
# Loading


def _read_model(path: str) -> onnx.ModelProto:
    import onnx
    if not os.path.exists(path):
        raise InputError("file not found", file=path, fix="check the path of the ONNX network")
    try:
        if path.endswith(".gz"):
            with gzip.open(path, "rb") as fh:
                return onnx.load_model_from_string(fh.read())
        return onnx.load(path)
    except Exception as exc:  # protobuf raises several unrelated types on garbage
        if isinstance(exc, OSError) and exc.errno:      # permission denied, a folder
            raise os_error_input(exc, path) from None
        raise InputError(f"not a readable ONNX model ({type(exc).__name__})", file=path,
                         fix="give an .onnx (or .onnx.gz) file exported by onnx/torch") from None


def _as_f64(a: np.ndarray) -> np.ndarray:
    """Float tensors in float64 (so probing is exact); integer tensors unchanged."""
    return a.astype(np.float64) if a.dtype.kind == "f" else a


@dataclass
class _Expr:
    """A tensor that is affine in earlier IR nodes: flat = bias + Σ terms[node] @ x[node]."""

    shape: tuple[int, ...]          # full ONNX shape, batch dimension included when present
    terms: dict[int, np.ndarray]
    bias: np.ndarray

    @property
    def size(self) -> int:
        return int(np.prod(self.shape)) if self.shape else 1


class _Builder:
    """Turns the ONNX graph into IR nodes, one ONNX node at a time."""

    def __init__(self, model: onnx.ModelProto, path: str) -> None:
        from onnx import helper
        self.model, self.path = model, path
        self.opset = [o for o in model.opset_import if o.domain in ("", "ai.onnx")]
        self.opset = self.opset or [helper.make_opsetid("", 13)]
        self.nodes: list[Affine | Relu | None] = [None]
        self.consts: dict[str, np.ndarray] = {}
        self.exprs: dict[str, _Expr] = {}
        self._evaluators: dict[tuple, ReferenceEvaluator] = {}

    def error(self, node: onnx.NodeProto, msg: str, fix: str) -> InputError:
        name = node.name or (node.output[0] if node.output else "?")
        where = f"node {token(name, 40)} ({node.op_type[:40]})"
        return InputError(msg, file=self.path, where=where, fix=fix)

    def run_node(self, node: onnx.NodeProto, inputs: list[np.ndarray]) -> list[np.ndarray]:
        """Evaluate one node with ONNX's reference semantics at the file's opset."""
        names = [f"i{k}" for k in range(len(node.input))]
        key = (node.op_type, tuple(node.output))  # id() of protobuf wrappers is reused
        if key not in self._evaluators:
            self._evaluators[key] = self._make_evaluator(node, names)
        feed = {n: v for k, (n, v) in enumerate(zip(names, inputs)) if node.input[k]}
        try:
            return [np.asarray(o) for o in self._evaluators[key].run(None, feed)]
        except Exception as exc:
            raise self.error(node, f"cannot evaluate this node ({type(exc).__name__}: "
                             f"{str(exc)[:120]})",
                             "check its attributes and input shapes") from None

    def _make_evaluator(self, node: onnx.NodeProto, names: list[str]) -> ReferenceEvaluator:
        import onnx
        from onnx import helper
        from onnx.reference import ReferenceEvaluator
        clone = helper.make_node(node.op_type, [n if node.input[k] else "" for k, n in
                                                enumerate(names)],
                                 [f"o{k}" for k in range(len(node.output))])
        clone.attribute.extend(node.attribute)
        g = helper.make_graph([clone], "probe",
                              [helper.make_tensor_value_info(n, onnx.TensorProto.UNDEFINED, None)
                               for k, n in enumerate(names) if node.input[k]],
                              [helper.make_tensor_value_info(f"o{k}", onnx.TensorProto.UNDEFINED,
                                                             None)
                               for k in range(len(node.output))])
        return ReferenceEvaluator(helper.make_model(g, opset_imports=self.opset))

    def add(self, node: Affine | Relu) -> int:
        self.nodes.append(node)
        return len(self.nodes) - 1

    def materialize(self, e: _Expr) -> int:
        """IR node holding expression e (reuses the node when e is exactly one node)."""
        if len(e.terms) == 1 and not np.any(e.bias):
            (nid, w), = e.terms.items()
            if w.shape[0] == w.shape[1] and np.array_equal(w, np.eye(w.shape[0])):
                return nid
        parents = sorted(e.terms)
        return self.add(Affine(parents, [e.terms[p] for p in parents], e.bias.copy()))

    def apply_affine(self, node: onnx.NodeProto, ins: list[_Expr | np.ndarray | None]) -> None:
        """Probe node on zero and unit inputs to get y = c + Σ M_k x_k, then compose."""
        var_slots = [k for k, v in enumerate(ins) if isinstance(v, _Expr)]
        allowed = _VAR_SLOTS[node.op_type]
        if allowed is not None and any(k not in allowed for k in var_slots):
            raise self.error(node, "a non-constant input where only a constant is supported",
                             "this operator is linear only with constant weights/indices")
        if node.op_type in ("Mul", "MatMul") and len(var_slots) > 1:
            raise self.error(node, "product of two non-constant tensors is not linear",
                             "only multiplication by constants is supported")

        def feed(vals: dict[int, np.ndarray]) -> list[np.ndarray]:
            out = []
            for k, v in enumerate(ins):
                if isinstance(v, _Expr):
                    out.append(vals.get(k, np.zeros(v.shape)).reshape(v.shape))
                else:
                    out.append(v)
            return out

        base = self.run_node(node, feed({}))
        cols: dict[int, list[list[np.ndarray]]] = {}
        for k in var_slots:
            e = ins[k]
            cols[k] = []
            for j in range(e.size):
                unit = np.zeros(e.size)
                unit[j] = 1.0
                outs = self.run_node(node, feed({k: unit}))
                cols[k].append([(o - b).ravel() for o, b in zip(outs, base)])
        for oi, name in enumerate(node.output):
            if not name:
                continue
            c = base[oi].astype(np.float64).ravel()
            terms: dict[int, np.ndarray] = {}
            for k in var_slots:
                m = np.stack([col[oi] for col in cols[k]], axis=1)     # (out, in_k)
                e = ins[k]
                c = c + m @ e.bias
                for nid, w in e.terms.items():
                    terms[nid] = terms.get(nid, 0) + m @ w
            self.exprs[name] = _Expr(tuple(base[oi].shape), terms, c)

    def convert(self) -> Network:
        from onnx import numpy_helper
        g = self.model.graph
        for init in g.initializer:
            try:
                self.consts[init.name] = _as_f64(numpy_helper.to_array(init))
            except Exception as exc:   # a damaged tensor: onnx raises TypeError, ValueError, ...
                raise InputError(f"initializer {token(init.name, 40)} cannot be read "
                                 f"({type(exc).__name__})", file=self.path,
                                 fix="re-export the network; the file is damaged") from None
        inputs = [i for i in g.input if i.name not in self.consts]
        if len(inputs) != 1 or len(g.output) != 1:
            raise InputError(f"{len(inputs)} inputs and {len(g.output)} outputs; need one each",
                             file=self.path, fix="export the network with one input and one output")
        shape = tuple(d.dim_value if d.dim_value > 0 else 1
                      for d in inputs[0].type.tensor_type.shape.dim)
        n_in = int(np.prod(shape)) if shape else 1
        self.nodes[0] = None
        self.exprs[inputs[0].name] = _Expr(shape, {0: np.eye(n_in)}, np.zeros(n_in))
        for node in g.node:
            try:
                self.convert_node(node)
            except InputError:
                raise
            except (ValueError, TypeError, IndexError, KeyError, AttributeError) as exc:
                # shapes or attributes that do not fit together in a damaged or odd file
                raise self.error(node, f"cannot convert this node ({type(exc).__name__}: "
                                 f"{str(exc)[:80]})", "check its inputs' shapes and its "
                                 "attributes, or re-export the network") from None
        out_name = g.output[0].name
        if out_name not in self.exprs:
            raise InputError("the output does not depend on the input", file=self.path,
                             fix="check the exported graph")
        out = self.exprs[out_name]
        out_id = self.materialize(out)
        if out_id != len(self.nodes) - 1 or out_id == 0:
            # the output must be the last node: add an identity affine on top
            self.add(Affine([out_id], [np.eye(out.size)], np.zeros(out.size)))
        for i, n in enumerate(self.nodes[1:], start=1):
            if isinstance(n, Affine) and (not np.all(np.isfinite(n.bias)) or
                                          any(not np.all(np.isfinite(w)) for w in n.weights)):
                raise InputError(f"NaN or infinite weights (layer {i})", file=self.path,
                                 fix="re-export the network; weights must be finite")
        return Network(n_in, self.nodes, inputs[0].name, out_name, shape, out.shape, self.path)

    def convert_node(self, node: onnx.NodeProto) -> None:
        op = node.op_type
        if op == "Constant":
            self.consts[node.output[0]] = _as_f64(self.run_node(node, [])[0])
            return
        ins: list[_Expr | np.ndarray | None] = []
        for name in node.input:
            if not name:
                ins.append(None)
            elif name in self.exprs:
                ins.append(self.exprs[name])
            elif name in self.consts:
                ins.append(self.consts[name])
            else:
                raise self.error(node, f"input {token(name, 40)} is not produced by any node",
                                 "the graph must be topologically sorted and complete")
        if all(not isinstance(v, _Expr) for v in ins) and op in AFFINE_OPS | _CONST_ONLY_OPS | {
                "Relu"}:
            outs = self.run_node(node, [v for v in ins])
            for name, v in zip(node.output, outs):
                self.consts[name] = v
            return
        if op == "Shape":
            (e,) = [v for v in ins if isinstance(v, _Expr)]
            self.consts[node.output[0]] = np.array(e.shape, dtype=np.int64)
            return
        if op == "Relu":
            e = ins[0]
            rid = self.add(Relu(self.materialize(e), e.size))
            self.exprs[node.output[0]] = _Expr(e.shape, {rid: np.eye(e.size)}, np.zeros(e.size))
            return
        if op not in AFFINE_OPS:
            raise self.error(node, f"unsupported operator {op[:40]}",
                             "supported: Relu and " + ", ".join(sorted(AFFINE_OPS)))
        self.apply_affine(node, ins)


def load_network(path: str) -> Network:
    """Read an ONNX (or .onnx.gz) file into a :class:`Network`; InputError on anything bad."""
    model = _read_model(path)
    return _Builder(model, path).convert()
