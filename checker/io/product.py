"""Several ONNX networks as one: the product graph of a VNN-LIB 2.0 query over several networks.

The product reads one input X = [x_1, ..., x_k] (each network's inputs flattened in C order, in
the query's declaration order) and writes one output Y = [y_1, ..., y_k] (outputs likewise).
Each part is the network's own graph, unchanged but for a name prefix: per graph input a Gather
of its slice of X and a Reshape to its shape, its nodes, and per graph output a Reshape to one
row, all joined by one Concat. A network of several inputs or outputs is its own product, so the
one-input one-output ONNX reader takes it; a hidden tensor of the query (a node output named in
``declare-hidden``) becomes one more output of its part, so constraints on it are output
constraints of the product. Gather, Reshape and Concat move values without arithmetic, so the product
computes exactly what the networks compute one by one, in the same precision; a query over
several networks (one network called twice, two networks whose outputs are compared) is then an
ordinary one-network query of the product, decided by the ordinary verifier, and its
counterexamples are re-checked by onnxruntime on the product file like any other.

Several networks may read the same product input (``takes``): the inputs a query ties
together (:mod:`checker.io.ties`).

Refused, with one line: networks of different opsets (one graph has one opset) or different
float element types (the product has one input type).
"""
from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from checker.errors import InputError

__all__ = ["product_model", "write_product"]

# the ONNX element types the product accepts: float and double
_FLOAT_TYPES = {1: "float32", 11: "float64"}


def graph_io(model, path: str) -> tuple[list, list]:
    """(input ValueInfos without the initializers, output ValueInfos) of a graph, in order."""
    inits = {t.name for t in model.graph.initializer}
    inputs = [i for i in model.graph.input if i.name not in inits]
    if not inputs or not model.graph.output:
        raise InputError(f"{len(inputs)} inputs and {len(model.graph.output)} outputs",
                         file=path, fix="export the network with its inputs and outputs")
    return inputs, list(model.graph.output)


def exposed(model, hidden: Sequence[str], path: str):
    """A copy of the model whose outputs are the named node outputs (hidden tensors of a query),
    then its own outputs; InputError naming one that no node writes."""
    import onnx
    from onnx import helper
    if not hidden:
        return model
    written = {o for n in model.graph.node for o in n.output if o}
    missing = [h for h in hidden if h not in written]
    if missing:
        raise InputError(f"no node of the network writes a tensor {missing[0]!r} (a hidden "
                         "tensor of the query)", file=path,
                         fix="give declare-hidden the name of a node output of this ONNX file")
    try:
        inferred = onnx.shape_inference.infer_shapes(model)
        types = {v.name: v.type.tensor_type.elem_type for v in inferred.graph.value_info}
    except Exception:                  # inference is best effort: the outputs' type then
        types = {}
    out_type = model.graph.output[0].type.tensor_type.elem_type
    copy = onnx.ModelProto()
    copy.CopyFrom(model)
    own = list(copy.graph.output)
    del copy.graph.output[:]
    copy.graph.output.extend([helper.make_tensor_value_info(h, types.get(h) or out_type, None)
                              for h in hidden] + own)
    return copy


def _dims(vi) -> list[int]:
    """A tensor's shape, symbolic or unknown dimensions (a batch) read as 1."""
    return [d.dim_value if d.dim_value > 0 else 1 for d in vi.type.tensor_type.shape.dim]


def _opset(model) -> int:
    return max((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")),
               default=1)


def product_model(models: Sequence, paths: Sequence[str],
                  takes: Sequence[np.ndarray] | None = None,
                  hidden: Sequence[Sequence[str]] | None = None):
    """The product ModelProto of ``models`` (read from ``paths``, named in messages).

    ``takes[k]``: the product inputs that feed network k's input elements, its graph inputs one
    after the other (default: each network its own consecutive slice); several networks may take
    the same product input. The outputs are, network by network, the node outputs named in
    ``hidden[k]`` (the query's hidden tensors), then the network's graph outputs, in order.
    """
    import onnx
    from onnx import helper, numpy_helper
    opsets = {_opset(m) for m in models}
    if len(opsets) != 1:
        each = ", ".join(f"{os.path.basename(p)}: {_opset(m)}" for m, p in zip(models, paths))
        raise InputError(f"the networks have different ONNX opsets ({each})", file=paths[0],
                         fix="export the networks with one opset")
    (opset,) = opsets
    if opset < 7:
        raise InputError(f"opset {opset} is older than 7, the oldest onnxruntime runs",
                         file=paths[0], fix="re-export the network with opset 7 or newer")
    types = set()
    nodes, inits, sizes, outs = [], [], [], []
    for k, (m, path) in enumerate(zip(models, paths)):
        m = exposed(m, hidden[k] if hidden else (), path)
        m = onnx.compose.add_prefix(m, prefix=f"n{k}_")       # a copy; names made unique
        vins, vouts = graph_io(m, path)
        elems = {v.type.tensor_type.elem_type for v in vins + vouts}
        if len(elems) != 1 or not elems <= set(_FLOAT_TYPES):
            raise InputError("inputs and outputs must be float32 or float64, all of one type",
                             file=path, fix="export the network with float tensors")
        types |= elems
        shapes = [_dims(v) for v in vins]
        n = sum(int(np.prod(sh)) if sh else 1 for sh in shapes)
        take = (np.arange(sum(sizes), sum(sizes) + n) if takes is None
                else np.asarray(takes[k])).astype(np.int64)
        if take.shape != (n,):
            raise InputError(f"the query gives the network {take.size} input elements, the file "
                             f"takes {n}", file=path, fix="pair each network with its own file")
        sizes.append(n)
        start = 0
        for j, (vin, shape) in enumerate(zip(vins, shapes)):
            size = int(np.prod(shape)) if shape else 1
            tag = f"n{k}_{j}_"
            inits += [numpy_helper.from_array(take[start:start + size], f"{tag}_take"),
                      numpy_helper.from_array(np.array(shape, dtype=np.int64), f"{tag}_shape")]
            nodes += [helper.make_node("Gather", ["X", f"{tag}_take"], [f"{tag}_flat"], axis=1),
                      helper.make_node("Reshape", [f"{tag}_flat", f"{tag}_shape"], [vin.name])]
            start += size
        nodes += list(m.graph.node)
        inits += list(m.graph.initializer)
        inits.append(numpy_helper.from_array(np.array([1, -1], dtype=np.int64), f"n{k}__row"))
        for j, vout in enumerate(vouts):
            nodes.append(helper.make_node("Reshape", [vout.name, f"n{k}__row"],
                                          [f"n{k}_{j}__out"]))
            outs.append(f"n{k}_{j}__out")
    if len(types) != 1:
        raise InputError("the networks mix float32 and float64 tensors", file=paths[0],
                         fix="export the networks with one float type")
    (elem,) = types
    nodes.append(helper.make_node("Concat", outs, ["Y"], axis=1))
    n_x = sum(sizes) if takes is None else int(max(int(t.max(initial=-1)) for t in
                                                   map(np.asarray, takes))) + 1
    graph = helper.make_graph(
        nodes, "product",
        [helper.make_tensor_value_info("X", elem, [1, n_x])],
        [helper.make_tensor_value_info("Y", elem, [1, "n_y"])], initializer=inits)
    # IR 4 or later: initializers need not be graph inputs (the parts' constants are not)
    ir = max(4, *(m.ir_version for m in models))
    product = helper.make_model(graph, opset_imports=[helper.make_opsetid("", opset)],
                                producer_name="checker-product")
    product.ir_version = ir
    return product


def write_product(paths: Sequence[str], folder: str,
                  takes: Sequence[np.ndarray] | None = None,
                  hidden: Sequence[Sequence[str]] | None = None) -> str:
    """Read the networks, write their product into ``folder``; the product file's path."""
    import onnx
    from checker.io.onnx_graph import read_model
    models = [read_model(p) for p in paths]
    product = product_model(models, paths, takes, hidden)
    try:
        onnx.checker.check_model(product)
    except onnx.checker.ValidationError as exc:
        raise InputError(f"the networks do not combine into one valid graph "
                         f"({str(exc).splitlines()[0][:120]})", file=paths[0],
                         fix="check each network with onnx.checker") from None
    out = os.path.join(folder, "product.onnx")
    with open(out + ".tmp", "wb") as fh:
        fh.write(product.SerializeToString())
    os.replace(out + ".tmp", out)
    return out
