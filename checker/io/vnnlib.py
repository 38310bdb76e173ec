"""VNN-LIB property file -> :class:`checker.spec.Spec` (a union of input boxes x disjuncts).

Which reader: a file that starts with ``(vnnlib-version ...)`` is VNN-LIB 2.0 and goes to the
reference parser (:mod:`checker.io.vnnlib2`, which hands its DNF back to this module's normal
form); every other file is read here (:func:`parse_vnnlib_own`):

* VNN-LIB 1.0: ``(declare-const X_i Real)`` / ``(declare-const Y_j Real)``, ``(assert F)`` where F
  nests ``and`` / ``or`` to any depth over comparisons ``<= >= < > =`` of linear terms built with
  ``+ - *`` (constants times variables in any order and nesting), numbers in any float notation
  (``1``, ``-1.5``, ``1e-3``, ``.5``, ``1.0E+2``), ``;`` comments, whitespace anywhere;
* comparisons that mix inputs X and outputs Y in one term (the joint conformance form
  ``U_lb <= Y_0 - (a . X + b) <= U_ub`` of this project), written as plain VNN-LIB 1.0 text.

This reader also knows the single-network subset of VNN-LIB 2.0 (one ``declare-network`` with one
input and one output tensor, elements ``X[i,j]`` flattened in C order, ``==``; other 2.0
constructs are rejected as unsupported): not used for 2.0 files any more, it is kept as the
independent second reader that the tests run beside the reference parser. ``.gz`` files are
read too.

Normal form (why it is exact): the conjunction of all asserts is expanded into disjunctive normal
form. In each conjunction, comparisons on one input variable alone are bounds of that query's
input box; every other comparison (on outputs, or mixing several variables) becomes a row
``a_x . x + a_y . y <= b`` of one :class:`Disjunct`. Conjunctions with equal boxes are grouped into
one :class:`Query`. This is a rewriting of the same set, with two deliberate enlargements that are
on the safe side for ``unsat`` (a proof over a superset of the violation set is a proof):

* strict ``<`` / ``>`` are read as ``<=`` / ``>=``: the violation set becomes its closure, a
  superset, so ``unsat`` stays sound; a counterexample could only differ on the boundary, a set of
  measure zero, and VNN-COMP itself checks counterexamples with a tolerance (a comparison of
  constants alone, such as ``(< 3 3)``, is evaluated exactly);
* a bound ``c * X_i <= k`` with ``|c| != 1`` gives ``X_i <= k / c`` rounded one ulp outward
  (``k / c`` is correctly rounded, so the next float out contains the true bound); with ``|c| = 1``
  the bound is exact.

Constants are read as the nearest float64; folding ``(* 2 (* 3 X_0))`` or sums of constants costs
at most a few float64 ulps, orders below the float32-inference margin the verifier applies to
every ``unsat``. Input constraints must give every query a bounded, non-empty box within the
float32 range (network inputs are float32), numbers are ASCII (``０.43`` is refused), and the
variable counts are checked against the network (:func:`check_sizes`); all errors are
:class:`InputError` with file, line:column and a fix.
"""
from __future__ import annotations

import gzip
import math
import os
import re
from collections.abc import Callable

import numpy as np

from checker.errors import InputError, os_error_input, token
from checker.io._declarations import Declarations, unsupported, xname
from checker.io._sexpr import SAtom, SList, Source, fold, read_sexprs
from checker.spec import Disjunct, Query, Spec

__all__ = ["read_vnnlib", "read_text", "parse_vnnlib", "parse_vnnlib_own", "check_sizes",
           "conjoin", "disjoin", "normalise_conjunctions", "MAX_DISJUNCTS"]

MAX_DISJUNCTS = 100_000          # DNF expansion limit: past it the file is rejected, not truncated

_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?\Z")   # ASCII only
_COMPARISONS = {"<=", ">=", "<", ">", "=", "=="}
_ARITH = {"+", "-", "*"}
_IO_HINT = ("a comparison takes exactly two terms, e.g. (<= Y_0 0.5); the linearizenn *_io.vnnlib "
            "files are known to be malformed this way: use the matching prop_*.vnnlib file")

# A linear term: ({variable index: coefficient}, constant). A constraint: (term, pos, strict)
# meaning term <= 0 (term < 0 when strict). A DNF: list of conjunctions, each a tuple of them.
_Lin = tuple[dict[int, float], float]
_Con = tuple[dict[int, float], float, int, bool]


def read_vnnlib(path: str) -> Spec:
    """Parse a .vnnlib (or .vnnlib.gz) file into a Spec; InputError on anything malformed."""
    return parse_vnnlib(read_text(path), os.fspath(path))


def read_text(path: str) -> str:
    """The text of a .vnnlib (or .vnnlib.gz) file; InputError if it cannot be read."""
    path = os.fspath(path)
    if not os.path.exists(path):
        raise InputError("file not found", file=path, fix="check the path of the VNN-LIB file")
    try:
        if path.endswith(".gz"):
            with gzip.open(path, "rt", encoding="utf-8") as fh:
                return fh.read()
        with open(path, encoding="utf-8") as fh:
            return fh.read()
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        if isinstance(exc, OSError) and exc.errno:      # permission denied, a folder
            raise os_error_input(exc, path) from None
        raise InputError(f"cannot read the file ({type(exc).__name__}: {exc})", file=path,
                         fix="give a UTF-8 text .vnnlib file (or a gzip of one)") from None


def parse_vnnlib(text: str, name: str = "<string>") -> Spec:
    """Parse VNN-LIB text; `name` is used in error messages.

    A file that starts with ``(vnnlib-version ...)`` is read by the VNN-LIB 2.0 reference parser
    (:mod:`checker.io.vnnlib2`) and must declare one network; any other by this module's reader.
    """
    from checker.io.vnnlib2 import is_vnnlib2, parse_vnnlib2
    if is_vnnlib2(text):
        return parse_vnnlib2(text, name).single_network_spec()
    return parse_vnnlib_own(text, name)


def parse_vnnlib_own(text: str, name: str = "<string>") -> Spec:
    """This module's own reader: VNN-LIB 1.0, and the single-network subset of 2.0.

    The 2.0 subset is kept as an independent second reader: tests compare it with the
    reference parser on every 2.0 file this project writes (two readers, one truth).
    """
    src = Source(text, name)
    forms = read_sexprs(src)
    vars_ = Declarations(src, forms)
    asserts = [f for f in forms if f.head == "assert"]
    for f in forms:
        if f.head not in ("assert", "declare-const", "declare-network", "vnnlib-version"):
            raise unsupported(src, f, "a top-level statement")
    common: list[_Con] = []             # asserts without 'or' (most of them): one conjunction
    cases: list[list[tuple[_Con, ...]]] = []
    for f in asserts:
        if len(f.items) != 2:
            raise src.error(f.pos, f"assert takes one formula, got {len(f.items) - 1}",
                            "write (assert (<= X_0 1.0)); combine several with (and ...)")
        dnf = _formula(src, vars_, f.items[1])
        if len(dnf) == 1:
            common.extend(dnf[0])
        else:
            cases.append(dnf)
    pos = asserts[0].pos if asserts else 0
    return normalise_conjunctions(src, vars_.n_x, vars_.n_y, lambda i: xname(vars_, i), common,
                                  conjoin(src, pos, cases))


def check_sizes(spec: Spec, n_inputs: int, n_outputs: int, vnnlib: str, onnx: str) -> None:
    """InputError unless the property declares exactly the network's inputs and outputs."""
    for what, ns, nn, v in (("inputs", spec.n_x, n_inputs, "X"),
                            ("outputs", spec.n_y, n_outputs, "Y")):
        if ns != nn:
            word = what if ns != 1 else what[:-1]
            raise InputError(f"the property declares {ns} {word} ({v}_0..{v}_{ns - 1}) but the "
                             f"network {os.path.basename(onnx)} has {nn}", file=vnnlib,
                             fix="pair the property with the network it was written for")


# --------------------------------------------------------------------------------------------
# Terms and formulas


def _linear(src: Source, vars_: Declarations, node: SAtom | SList) -> _Lin:
    """The linear term a node denotes, or InputError (non-linear, unknown name, bad operator)."""

    def children(n: SAtom | SList) -> tuple[SAtom | SList, ...]:
        if isinstance(n, SAtom):
            return ()
        if n.head not in _ARITH:
            if n.head in _COMPARISONS or n.head in ("and", "or"):
                raise src.error(n.pos, f"{token(n.head)} where a number or variable is expected",
                                "a comparison compares two arithmetic terms")
            if n.head is None or _NUMBER.match(n.head) or n.head in vars_.names:
                raise src.error(n.pos, "a parenthesised term must start with an operator",
                                "write (+ a b), (- a b) or (* c X_0); " + _IO_HINT)
            raise unsupported(src, n, "an arithmetic operator")
        if len(n.items) < 2:
            raise src.error(n.pos, f"{token(n.head)} needs at least one argument",
                            f"write ({n.head} a b)")
        return n.items[1:]

    def combine(n: SAtom | SList, vals: list[_Lin]) -> _Lin:
        if isinstance(n, SAtom):
            if _NUMBER.match(n.text):
                v = float(n.text)
                if not math.isfinite(v):
                    raise src.error(n.pos, f"number {token(n.text)} is outside the float64 range",
                                    "use a finite constant")
                return {}, v
            return {vars_.index(n): 1.0}, 0.0
        if n.head == "+":
            return _sum(vals, [1.0] * len(vals))
        if n.head == "-":
            return _sum(vals, [-1.0] if len(vals) == 1 else [1.0] + [-1.0] * (len(vals) - 1))
        return _product(src, n, vals)

    if isinstance(node, SAtom):                # the common case: a name or a number
        return combine(node, [])
    return fold(node, children, combine)


def _sum(vals: list[_Lin], signs: list[float]) -> _Lin:
    """Σ sign_k · term_k."""
    coefs: dict[int, float] = {}
    const = 0.0
    for (c, k), s in zip(vals, signs):
        for i, a in c.items():
            coefs[i] = coefs.get(i, 0.0) + s * a
        const += s * k
    return coefs, const


def _product(src: Source, node: SList, vals: list[_Lin]) -> _Lin:
    """Product of terms of which at most one has variables (else non-linear: InputError)."""
    scale, term = 1.0, None
    for c, k in vals:
        if any(c.values()):
            if term is not None:
                raise src.error(node.pos, "non-linear term: a product of two terms with variables",
                                "only constants times variables are linear")
            term = (c, k)
        else:
            scale *= k
    if term is None:
        return {}, scale
    return {i: scale * a for i, a in term[0].items()}, scale * term[1]


def _formula(src: Source, vars_: Declarations, node: SAtom | SList) -> list[tuple[_Con, ...]]:
    """DNF of a Boolean formula: a list of conjunctions of `term <= 0` constraints."""

    def children(n: SAtom | SList) -> tuple[SAtom | SList, ...]:
        if isinstance(n, SAtom):
            raise src.error(n.pos, f"{token(n.text)} where a formula is expected",
                            "assert a comparison such as (<= Y_0 0.5), or an and/or of them")
        if n.head in ("and", "or"):
            if len(n.items) < 2:
                raise src.error(n.pos, f"empty ({n.head})", "give it at least one formula")
            return n.items[1:]
        return ()

    def combine(n: SList, vals: list[list[tuple[_Con, ...]]]) -> list[tuple[_Con, ...]]:
        if n.head == "and":
            return conjoin(src, n.pos, vals)
        if n.head == "or":
            return disjoin(src, n.pos, vals)
        return [_comparison(src, vars_, n)]

    return fold(node, children, combine)


def _comparison(src: Source, vars_: Declarations, n: SList) -> tuple[_Con, ...]:
    """(<= a b) -> a - b <= 0, etc.; strict is kept only for comparisons of constants.

    A strict comparison with variables is decided as its closure (see the module docstring).
    """
    if n.head not in _COMPARISONS:
        if n.head in _ARITH or n.head is None:
            raise src.error(n.pos, "an arithmetic term where a formula is expected",
                            "compare it: (<= term 0.5)")
        raise unsupported(src, n, "a formula")
    if len(n.items) != 3:
        k = len(n.items) - 1
        raise src.error(n.pos, f"malformed comparison: '{n.head}' has {k} argument"
                        f"{'' if k == 1 else 's'}, it needs 2", _IO_HINT)
    (ca, ka), (cb, kb) = (_linear(src, vars_, a) for a in n.items[1:])
    diff = _sum([(ca, ka), (cb, kb)], [1.0, -1.0])            # a - b
    if not (math.isfinite(diff[1]) and all(math.isfinite(v) for v in diff[0].values())):
        # folding constants overflowed (1e200 * 1e200) or cancelled infinities (nan): the
        # comparison is no longer the one written, so it is refused, never guessed at
        raise src.error(n.pos, "the constants of this comparison overflow float64 when folded "
                        "(|value| > 1.8e308)", "scale the comparison so that every product "
                        "and sum of constants stays finite")
    neg = _sum([diff], [-1.0])                                # b - a
    strict = n.head in ("<", ">")
    if n.head in ("<=", "<"):
        return ((*diff, n.pos, strict),)
    if n.head in (">=", ">"):
        return ((*neg, n.pos, strict),)
    return ((*diff, n.pos, False), (*neg, n.pos, False))


def conjoin(src: Source, pos: int, vals: list[list[tuple[_Con, ...]]]) -> list[tuple[_Con, ...]]:
    """Conjunction of DNFs: all combinations of one conjunction from each."""
    out: list[tuple[_Con, ...]] = [()]
    for v in vals:
        if len(out) * len(v) > MAX_DISJUNCTS:
            raise _too_many(src, pos)
        out = [a + b for a in out for b in v]
    return out


def disjoin(src: Source, pos: int, vals: list[list[tuple[_Con, ...]]]) -> list[tuple[_Con, ...]]:
    """Disjunction of DNFs: their conjunctions side by side."""
    out = [t for v in vals for t in v]
    if len(out) > MAX_DISJUNCTS:
        raise _too_many(src, pos)
    return out


def _too_many(src: Source, pos: int) -> InputError:
    """The error for a DNF past MAX_DISJUNCTS."""
    return src.error(pos, f"the property expands to more than {MAX_DISJUNCTS} disjuncts",
                     "split it into several files, one per case")


# --------------------------------------------------------------------------------------------
# Normal form


class _Conjunction:
    """One conjunction being normalised: box bounds (with where they came from) and rows."""

    def __init__(self, n_x: int) -> None:
        self.n_x = n_x
        self.lo, self.hi = [-math.inf] * n_x, [math.inf] * n_x
        self.lo_at: list[int | None] = [None] * n_x
        self.hi_at: list[int | None] = [None] * n_x
        self.rows: list[tuple[dict[int, float], float]] = []
        self.feasible = True

    def copy(self) -> _Conjunction:
        """An independent copy (the shared part is folded once, then copied per case)."""
        c = _Conjunction.__new__(_Conjunction)
        c.n_x, c.feasible, c.rows = self.n_x, self.feasible, list(self.rows)
        c.lo, c.hi, c.lo_at, c.hi_at = list(self.lo), list(self.hi), list(self.lo_at), \
            list(self.hi_at)
        return c

    def share_bounds(self, group: list[int]) -> None:
        """Inputs known equal: each gets the tightest bounds of the group."""
        k_lo = max(group, key=lambda i: self.lo[i])
        k_hi = min(group, key=lambda i: self.hi[i])
        for i in group:
            self.lo[i], self.lo_at[i] = self.lo[k_lo], self.lo_at[k_lo]
            self.hi[i], self.hi_at[i] = self.hi[k_hi], self.hi_at[k_hi]

    def add(self, constraints) -> None:
        """Fold constraints `term <= 0` in: one-input ones tighten the box, others are rows."""
        n_x = self.n_x
        for coefs, const, pos, strict in constraints:
            nz = {i: a for i, a in coefs.items() if a != 0.0}
            if not nz:                                     # a comparison of constants: exact
                if not (const < 0.0 if strict else const <= 0.0):
                    self.feasible = False
            elif len(nz) == 1 and next(iter(nz)) < n_x:
                (i, a), = nz.items()
                bound = -const / a + 0.0    # correctly rounded; exact when |a| = 1; no -0.0
                if a > 0:                   # a x + k <= 0  <=>  x <= -k/a
                    bound = bound if a == 1.0 else math.nextafter(bound, math.inf)
                    if bound < self.hi[i]:
                        self.hi[i], self.hi_at[i] = bound, pos
                else:                       # x >= -k/a
                    bound = bound if a == -1.0 else math.nextafter(bound, -math.inf)
                    if bound > self.lo[i]:
                        self.lo[i], self.lo_at[i] = bound, pos
            else:
                self.rows.append((nz, -const))


def normalise_conjunctions(src: Source, n_x: int, n_y: int, xname: Callable[[int], str],
                           common: list[_Con], cases: list[tuple[_Con, ...]],
                           tied: list[list[int]] = ()) -> Spec:
    """Boxes from one-input bounds, rows from the rest, grouped into queries by box.

    ``common`` holds the constraints shared by every conjunction (asserts without ``or``), so
    they are folded once; ``cases`` is the DNF of the remaining asserts; ``xname(i)`` is the
    file's name of input i (for messages). Variables 0..n_x-1 are inputs, then n_y outputs.
    ``tied``: groups of inputs that ``common`` asserts equal (``(== A[0] X[0])``); each member
    gets the intersection of the group's bounds (implied, so the set is unchanged; a tied copy
    needs no bounds of its own), and the equalities stay as rows.
    """
    n = n_x + n_y
    if n_x == 0:
        raise src.error(None, "no input variables declared",
                        "declare the network's inputs, e.g. (declare-const X_0 Real)")
    base = _Conjunction(n_x)
    base.add(common)
    groups: dict[bytes, tuple[np.ndarray, list[Disjunct]]] = {}
    empty: str | None = None
    for case in cases:
        conj = base.copy() if case else base
        conj.add(case)
        if not conj.feasible:
            continue
        for group in tied:
            conj.share_bounds(group)
        lo, hi = np.array(conj.lo), np.array(conj.hi)
        _check_bounded(src, xname, lo, hi)
        _check_float32(src, xname, conj)
        bad = np.flatnonzero(lo > hi)
        if bad.size:
            i = int(bad[0])
            empty = empty or (f"empty input box: {xname(i)} >= {float(lo[i])!r} (at "
                              f"{src.where(conj.lo_at[i])}) and <= {float(hi[i])!r} (at "
                              f"{src.where(conj.hi_at[i])})")
            continue
        box = np.stack([lo, hi], axis=1)
        a = np.zeros((len(conj.rows), n))
        for r, (nz, _) in enumerate(conj.rows):
            a[r, list(nz)] = list(nz.values())
        d = Disjunct(a[:, :n_x].copy(), a[:, n_x:].copy(), np.array([b for _, b in conj.rows]))
        groups.setdefault(box.tobytes(), (box, []))[1].append(d)
    if not groups:
        raise src.error(None, empty or "the assertions can never hold together (a comparison "
                        "of constants is false)", "check the input bounds and the constants")
    queries = tuple(Query(box, tuple(ds)) for box, ds in groups.values())
    return Spec(n_x, n_y, queries)


_F32_MAX = float(np.finfo(np.float32).max)


def _check_float32(src: Source, xname: Callable[[int], str], conj: _Conjunction) -> None:
    """InputError for an input bound beyond the float32 range.

    Why refused rather than clipped: networks read float32 inputs, so no input can take such a
    value, and the bound arithmetic on ~1e308 overflows to inf (a timeout after many warnings,
    not an answer). Clipping would silently change the property.
    """
    for arr, at, word in ((conj.lo, conj.lo_at, "lower"), (conj.hi, conj.hi_at, "upper")):
        for i, v in enumerate(arr):
            if abs(v) > _F32_MAX:
                raise src.error(at[i], f"the {word} bound {v:.6g} of {xname(i)} is beyond "
                                "the float32 range (|x| <= 3.4e38), which network inputs have",
                                "bound every input within -3.4e38 .. 3.4e38")


def _check_bounded(src: Source, xname: Callable[[int], str], lo: np.ndarray,
                   hi: np.ndarray) -> None:
    """InputError naming the first input without a finite lower or upper bound."""
    for side, arr, word in (("lower", lo, ">="), ("upper", hi, "<=")):
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            name = xname(int(bad[0]))
            raise src.error(None, f"input {name} has no {side} bound, so the input box is "
                            "unbounded", f"add (assert ({word} {name} <number>))")
