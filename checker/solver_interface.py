"""``checker verify QUERY --network N=FILE``: the VNN-LIB 2.0 standard's solver command line (its
chapter "Solver Command-line Interface").

``verify``: the query is read by the reference parser (:mod:`checker.io.vnnlib2`); each network
declaration not marked ``equal-to`` needs exactly one ``--network NAME=FILE.onnx``, and a
declared element type other than ``real`` must be the ONNX file's (else an error, as the
standard requires). One network is verified as it is; several are composed into their product
graph (:mod:`checker.io.product`) and verified as one; inputs the query ties together
(``(== A[0] X[0])``) are fed from one product input (:mod:`checker.io.ties`). The first line on stdout is ``sat``,
``unsat``, ``unknown`` or ``timed-out``; after ``sat`` come the assignment lines of every
declared tensor (:mod:`checker.io.assignment`), whose outputs are onnxruntime's on each original
file, and the property is checked on exactly those values before anything is printed (a product
whose counterexample the separate files do not reproduce is answered ``unknown``). A valid query
beyond the bounds (hidden nodes, several inputs per network, products of variables, ``!=``) is
``unknown`` with its one-line reason on stderr; bad input is one line on stderr and exit 2.
``supports`` is :mod:`checker.capabilities`.
"""
from __future__ import annotations

import os
import re
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from checker.errors import InputError, token

__all__ = ["Answer", "parse_network_flags", "verify_query", "VERDICT_WORDS"]

# the engine's verdicts in the standard's words
VERDICT_WORDS = {"sat": "sat", "unsat": "unsat", "unknown": "unknown", "timeout": "timed-out"}
_ONNX_TYPES = {1: "float32", 11: "float64", 10: "float16", 16: "bfloat16", 6: "int32",
               7: "int64", 3: "int8", 2: "uint8", 9: "bool"}


@dataclass
class Answer:
    """What ``verify`` prints: the verdict word, the assignment lines (sat), why (unknown)."""

    result: str
    seconds: float
    assignment: list[str] | None = None
    reason: str | None = None
    stats: dict | None = None

    def as_json(self) -> dict:
        """The ``--json`` object: result, seconds, the assignment {name: [values]} or null."""
        cex = None
        if self.assignment:
            from checker.io.assignment import read_assignment
            cex = {k: v[2].tolist() for k, v in read_assignment("\n".join(self.assignment)).items()}
        return {"result": self.result, "seconds": round(self.seconds, 4), "assignment": cex,
                "reason": self.reason}


def parse_network_flags(flags: list[str]) -> dict[str, str]:
    """``--network NAME=FILE`` values -> {name: file}; InputError on a malformed or repeated one."""
    out: dict[str, str] = {}
    for f in flags:
        name, eq, path = f.partition("=")
        if not eq or not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", name) or not path:
            raise InputError(f"--network {token(f, 60)} is not NAME=FILE", where="--network",
                             fix="give the declared network's name, '=', and its ONNX file: "
                             "--network N=net.onnx")
        if name in out:
            raise InputError(f"network {token(name)} is given twice", where="--network",
                             fix="give each network once")
        out[name] = path
    return out


def _files_per_network(query, given: dict[str, str]) -> list[str]:
    """The ONNX file of every declared network, in declaration order (equal-to: its model's)."""
    need = query.models()
    missing = [n for n in need if n not in given]
    extra = [n for n in given if n not in need]
    if missing:
        raise InputError(f"no --network for {', '.join(map(repr, missing))}", file=query.path,
                         fix=" ".join(f"--network {n}=FILE.onnx" for n in missing) +
                         " (networks marked equal-to take their model's file)")
    if extra:
        equal = [n for n in extra if any(d.name == n for d in query.networks)]
        why = "is equal-to another network, whose file it uses" if equal else "is not declared"
        raise InputError(f"--network {extra[0]!r} {why}", file=query.path,
                         fix="give one --network per declared network not marked equal-to: "
                         + ", ".join(need))
    return [given[n.model] for n in query.networks]


def _check_types(query, files: list[str]) -> list[tuple[int, int]]:
    """Declared element types against the ONNX files; (input size, output size) per network."""
    from checker.io.onnx_graph import _read_model
    from checker.io.product import _dims, _io
    sizes = []
    for decl, path in zip(query.networks, files):
        vin, vout = _io(_read_model(path), path)
        for t, vi in ((decl.input, vin), (decl.output, vout)):
            onnx_type = _ONNX_TYPES.get(vi.type.tensor_type.elem_type,
                                        f"element type {vi.type.tensor_type.elem_type}")
            if t.element_type != "real" and t.element_type != onnx_type:
                raise InputError(f"{t.name} is declared {t.element_type} but the network's "
                                 f"{'input' if t is decl.input else 'output'} {token(vi.name)} is "
                                 f"{onnx_type}", file=path, fix=f"declare {t.name} as "
                                 f"{onnx_type} (or real) in {os.path.basename(query.path)}")
        n_in = int(np.prod(_dims(vin)))
        if n_in != decl.input.size:
            raise InputError(f"network {decl.name!r} declares {decl.input.size} input elements "
                             f"({decl.input.name} {list(decl.input.shape)}) but the file has "
                             f"{n_in}", file=path, fix="pair each network with its own file")
        sizes.append((n_in, decl.output.size))
    return sizes


def _run_each(files: list[str], sizes: list[tuple[int, int]], x: np.ndarray) -> list[np.ndarray]:
    """onnxruntime outputs of each original network on its slice of the product input x."""
    import onnxruntime as ort
    from checker.io.onnx_graph import _read_model
    from checker.io.product import _dims, _io
    outs, start = [], 0
    for path, (n_in, _) in zip(files, sizes):
        model = _read_model(path)
        vin, _ = _io(model, path)
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.log_severity_level = 3
        sess = ort.InferenceSession(model.SerializeToString(), so,
                                    providers=["CPUExecutionProvider"])
        dtype = np.float64 if vin.type.tensor_type.elem_type == 11 else np.float32
        feed = x[start:start + n_in].astype(dtype).reshape(_dims(vin))
        outs.append(np.asarray(sess.run(None, {vin.name: feed})[0], dtype=np.float64).ravel())
        start += n_in
    return outs


def verify_query(query_path: str, networks: dict[str, str], options,
                 load: Callable[[str], object] | None = None) -> Answer:
    """Decide a VNN-LIB 2.0 query over the given networks (see the module docstring)."""
    from checker.io.vnnlib import read_text
    from checker.io.vnnlib2 import Unsupported, is_vnnlib2, parse_vnnlib2
    t0 = time.perf_counter()
    text = read_text(query_path)
    if not is_vnnlib2(text):
        raise InputError("not a VNN-LIB 2.0 query (it does not start with (vnnlib-version <2.0>))",
                         file=query_path, fix="for a VNN-LIB 1.0 property: checker verify "
                         "MODEL.onnx PROP.vnnlib")
    try:
        query = parse_vnnlib2(text, query_path)
    except Unsupported as exc:
        return Answer("unknown", time.perf_counter() - t0, reason=exc.one_line())
    files = _files_per_network(query, networks)
    sizes = _check_types(query, files)
    if load is None:
        from checker.io.onnx_graph import load_network as load
    from checker.verify import verify
    spec, ties = query.spec, None
    if len(files) > 1:
        from checker.io.ties import find_ties
        ties = find_ties(spec)
        if ties is not None:
            spec = ties.reduce_spec(spec)
            if spec is None:            # no input meets the ties and the boxes together
                return Answer("unsat", time.perf_counter() - t0,
                              stats={"found_by": "the tied inputs' boxes do not meet"})
    with tempfile.TemporaryDirectory(prefix="checker-product-") as tmp:
        if len(files) == 1:
            path = files[0]
        else:
            from checker.io.product import write_product
            takes = None if ties is None else [
                ties.rep[d.input.offset:d.input.offset + d.input.size] for d in query.networks]
            path = write_product(files, tmp, takes)
        net = load(path)
        outs = _run_each(files, sizes, np.zeros(query.spec.n_x))      # output sizes, as run
        for decl, y, path_k in zip(query.networks, outs, files):
            if y.size != decl.output.size:
                raise InputError(f"network {decl.name!r} declares {decl.output.size} output "
                                 f"elements ({decl.output.name} {list(decl.output.shape)}) but "
                                 f"the file computes {y.size}", file=path_k,
                                 fix="pair each network with its own file")
        if (net.n_inputs, net.n_outputs) != (spec.n_x, spec.n_y):
            raise InputError(f"the networks have {net.n_inputs} inputs and {net.n_outputs} "
                             f"outputs in all, the query {spec.n_x} and {spec.n_y}",
                             file=query_path, fix="pair the query with its networks")
        res = verify(net, spec, options)
    word = VERDICT_WORDS[res.verdict.value]
    if word != "sat":
        return Answer(word, time.perf_counter() - t0, stats=dict(res.stats))
    x = np.asarray(res.counterexample[0], dtype=np.float64)
    if ties is not None:
        x = ties.expand(x)
    y = np.concatenate(_run_each(files, sizes, x))
    if not any(bool(q.violated_at(x[None], y[None])[0]) for q in query.spec.queries):
        return Answer("unknown", time.perf_counter() - t0, stats=dict(res.stats),
                      reason="the product graph's counterexample does not violate the property "
                      "when each network runs on its own file")
    return Answer("sat", time.perf_counter() - t0, _assignment(query, x, y), stats=dict(res.stats))


def _assignment(query, x: np.ndarray, y: np.ndarray) -> list[str]:
    """The standard's assignment lines: per network its input, then its output."""
    from checker.io.assignment import assignment_lines
    tensors = []
    for d in query.networks:
        for t, vec in ((d.input, x), (d.output, y)):
            tensors.append((t.name, t.element_type, t.shape, vec[t.offset:t.offset + t.size]))
    return assignment_lines(tensors)
