"""VNN-LIB variable declarations: names -> indices of the (X, Y) vector, and 'unsupported'.

VNN-LIB 1.0 declares scalars ``(declare-const X_i Real)`` / ``(declare-const Y_j Real)``; they
must be numbered 0.. without gaps. The single-network subset of VNN-LIB 2.0 declares one input and
one output tensor inside ``(declare-network ...)``; element ``X[i,j]`` is flattened in C order,
exactly as :mod:`checker.io.onnx_graph` flattens the network's input. Inputs come first in the
global numbering (0 .. n_x-1), then outputs. Everything else of 2.0 is refused with a message
saying it is unsupported (guessing its meaning could turn a property into a different one).
"""
from __future__ import annotations

import math
import re

import numpy as np

from checker.errors import InputError, token
from checker.io._sexpr import SAtom, SList, Source

__all__ = ["Declarations", "unsupported", "xname"]

_V1_NAME = re.compile(r"([XY])_([0-9]+)\Z")
_UNSUPPORTED = {
    "!=": "'!=' is not a convex constraint and is not supported",
    "not": "'not' is not part of VNN-LIB; negate the comparison instead",
    "=>": "'=>' is not part of VNN-LIB; rewrite it with 'or'",
    "/": "division is not part of VNN-LIB; multiply by the reciprocal instead",
    "declare-hidden": "hidden-node constraints (VNN-LIB 2.0 declare-hidden) are unsupported",
    "equal-to": "several networks (VNN-LIB 2.0 equal-to) are unsupported",
    "isomorphic-to": "several networks (VNN-LIB 2.0 isomorphic-to) are unsupported",
    "initialized": "initialized inputs (VNN-LIB 2.1) are unsupported",
}

def unsupported(src: Source, node: SAtom | SList, what: str) -> InputError:
    """The 'unsupported' error for a form this reader does not handle."""
    head = node.text if isinstance(node, SAtom) else (node.head or "(...)")
    msg = _UNSUPPORTED.get(head, f"{token(head)} is not supported as {what}")
    return src.error(node.pos, msg, "supported: VNN-LIB 1.0 (declare-const, assert, and, or, "
                     "<= >= < > =, + - *) and 2.0 with one network, one input and one output")


class Declarations:
    """Variable names -> indices: X elements first (0..n_x-1), then Y elements."""

    def __init__(self, src: Source, forms: list[SList]) -> None:
        self.src = src
        self.names: dict[str, int] = {}
        self.tensors: dict[str, str] = {}           # 2.0 tensor name -> how to index it
        versions = [f for f in forms if f.head == "vnnlib-version"]
        if versions:
            self._v2(versions, forms)
        else:
            self._v1(forms)

    def _v1(self, forms: list[SList]) -> None:
        """VNN-LIB 1.0: scalars X_i / Y_j numbered without gaps."""
        seen: dict[str, dict[int, int]] = {"X": {}, "Y": {}}
        for f in forms:
            if f.head == "declare-network":
                raise self.src.error(f.pos, "declare-network needs a (vnnlib-version <2.0>) line",
                                     "add (vnnlib-version <2.0>) as the first line")
            if f.head != "declare-const":
                continue
            if len(f.items) != 3 or not all(isinstance(i, SAtom) for i in f.items[1:]):
                raise self.src.error(f.pos, "malformed declaration",
                                     "write (declare-const X_0 Real)")
            name, typ = f.items[1], f.items[2]
            m = _V1_NAME.match(name.text)
            if not m:
                raise self.src.error(name.pos,
                                     f"variable {token(name.text)} is neither X_i nor Y_i",
                                     "VNN-LIB 1.0 names inputs X_0, X_1, ... and outputs Y_0, ...")
            if typ.text != "Real":
                raise self.src.error(typ.pos, f"type {token(typ.text)} is not supported",
                                     "declare every variable as Real")
            if int(m.group(2)) in seen[m.group(1)]:
                raise self.src.error(name.pos, f"{name.text} is declared twice",
                                     "remove the second declaration")
            seen[m.group(1)][int(m.group(2))] = name.pos
        for v in "XY":
            for k in range(len(seen[v])):
                if k not in seen[v]:
                    bad = max(seen[v])
                    raise self.src.error(seen[v][bad], f"{v}_{bad} declared but {v}_{k} is not",
                                         f"declare {v}_0 .. {v}_{len(seen[v]) - 1} without gaps")
        self.n_x, self.n_y = len(seen["X"]), len(seen["Y"])
        self.names = {f"X_{i}": i for i in range(self.n_x)}
        self.names.update({f"Y_{j}": self.n_x + j for j in range(self.n_y)})
        self.x_name, self.y_name = "X_i", "Y_j"

    def _v2(self, versions: list[SList], forms: list[SList]) -> None:
        """VNN-LIB 2.0: one network, one input and one output tensor."""
        v = versions[0]
        if forms[0] is not v or len(versions) > 1:
            raise self.src.error(v.pos, "(vnnlib-version ...) must come first, once",
                                 "move it to the top of the file")
        if len(v.items) != 2 or not re.fullmatch(r"<2\.\d+>", getattr(v.items[1], "text", "")):
            raise self.src.error(v.pos, "unsupported VNN-LIB version",
                                 "this checker reads VNN-LIB 1.0 and the single-network subset "
                                 "of 2.x")
        nets = [f for f in forms if f.head == "declare-network"]
        if any(f.head == "declare-const" for f in forms):
            raise self.src.error(next(f for f in forms if f.head == "declare-const").pos,
                                 "declare-const in a VNN-LIB 2.0 file",
                                 "declare tensors inside (declare-network ...)")
        if len(nets) != 1:
            raise self.src.error(nets[1].pos if nets else v.pos,
                                 f"{len(nets)} networks declared; exactly one is supported",
                                 "split the query into one file per network")
        decl = {"declare-input": [], "declare-output": []}
        for item in nets[0].items[2:]:
            head = item.head if isinstance(item, SList) else None
            if head not in decl:
                raise unsupported(self.src, item, "a network declaration")
            decl[head].append(item)
        for head in decl:
            if len(decl[head]) != 1:
                raise self.src.error(nets[0].pos, f"{len(decl[head])} {head} statements; exactly "
                                     "one is supported", "declare one input and one output tensor")
        sizes = [self._tensor(decl[h][0]) for h in ("declare-input", "declare-output")]
        (self.x_name, self.n_x, xshape), (self.y_name, self.n_y, yshape) = sizes
        if self.x_name == self.y_name:
            raise self.src.error(decl["declare-output"][0].pos, "input and output share a name",
                                 "give them different names")
        for (name, _, shape), base in zip(sizes, (0, self.n_x)):
            self.tensors[name] = (base, shape)

    def _tensor(self, form: SList) -> tuple[str, int, tuple[int, ...]]:
        """(name, number of elements, shape) of a declare-input/output."""
        items = form.items
        if len(items) == 4 and isinstance(items[3], SAtom) and items[3].text == "initialized":
            raise unsupported(self.src, items[3], "an input option")
        m = (len(items) == 3 and isinstance(items[1], SAtom) and isinstance(items[2], SAtom)
             and re.fullmatch(r"(\w+)\[([0-9,]*)\]", items[2].text, re.ASCII))
        if not m or not re.fullmatch(r"[A-Za-z]\w*", items[1].text, re.ASCII):
            raise self.src.error(form.pos, "malformed tensor declaration",
                                 "write (declare-input X Real [3]) or (declare-output Y Real [])")
        if m.group(1) not in ("Real", "real", "float32", "float64"):
            raise self.src.error(items[2].pos, f"element type {token(m.group(1))} is not supported",
                                 "use real, float32 or float64")
        shape = tuple(int(d) for d in m.group(2).split(",")) if m.group(2) else ()
        return items[1].text, math.prod(shape), shape

    def index(self, atom: SAtom) -> int:
        """Global variable index of a name (X_3, or X[0,3] in 2.0), or InputError."""
        text = atom.text
        if text in self.names:
            return self.names[text]
        base, _, rest = text.partition("[")
        if base in self.tensors:
            start, shape = self.tensors[base]
            try:                         # ASCII digits only: int() would read '１' as 1
                idx = tuple(int(d) for d in rest.rstrip("]").split(",")) if rest else ()
                if rest and not re.fullmatch(r"[0-9,]*\]", rest):
                    idx = None
            except ValueError:
                idx = None
            if idx is not None and len(idx) == len(shape) and all(
                    0 <= i < d for i, d in zip(idx, shape)):
                return start + (int(np.ravel_multi_index(idx, shape)) if shape else 0)
            raise self.src.error(atom.pos, f"{token(text)}: not an element of {base}, whose "
                                 "shape is "
                                 f"{list(shape)}", f"write {base}" + ("" if not shape else
                                 "[" + ",".join("0" for _ in shape) + "] .. within the shape"))
        raise self.src.error(atom.pos, f"{token(text)} is not a declared variable or a number",
                             f"declare it first (inputs {self.x_name}, outputs {self.y_name})")


def xname(vars_: Declarations, i: int) -> str:
    """The file's name of input element i (X_3, or X[0,3] in VNN-LIB 2.0)."""
    if f"X_{i}" in vars_.names:
        return f"X_{i}"
    (name, (start, shape)), = [(n, t) for n, t in vars_.tensors.items() if t[0] == 0]
    idx = np.unravel_index(i - start, shape) if shape else ()
    return f"{name}[{','.join(str(int(k)) for k in idx)}]" if shape else name
