"""What the verifier decides: a VNN-COMP property in normal form.

A :class:`Spec` is a union of :class:`Query` objects. A query holds an input box and a
disjunction of :class:`Disjunct` polytopes over (X, Y); the property is **violated** (``sat``,
a counterexample exists) iff for some query there is x in its box with y = N(x) such that for
some disjunct every row holds::

    A_x @ x + A_y @ y <= b        (all rows of one disjunct)

Plain VNN-LIB 1.0 output constraints have ``A_x = 0``; the joint input-output form of this
project's conformance queries fills both. Strict ``<`` is read as ``<=`` (the sound side for
``unsat``: a larger violation set). The parser lives in ``checker/io/vnnlib.py``.
"""
from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

__all__ = ["Disjunct", "Query", "Spec", "Verdict"]


class Verdict(Enum):
    """The closed set of answers; VNN-COMP words appear only in front ends."""

    VIOLATED = "sat"        # a counterexample exists (confirmed with onnxruntime)
    HOLDS = "unsat"         # proved: no x in the box violates the property
    TIMEOUT = "timeout"
    UNKNOWN = "unknown"


@dataclass(frozen=True)
class Disjunct:
    """Rows A_x x + A_y y <= b, all of which must hold for a violation."""

    a_x: np.ndarray   # (m, n_x)
    a_y: np.ndarray   # (m, n_y)
    b: np.ndarray     # (m,)

    def satisfied(self, x: np.ndarray, y: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Per row of batched x (N, n_x), y (N, n_y): do all rows hold (within tol)?"""
        lhs = x @ self.a_x.T + y @ self.a_y.T
        return np.all(lhs <= self.b + tol, axis=1)


@dataclass(frozen=True)
class Query:
    """One input box (n_x, 2) and the disjuncts whose union is the violation set."""

    input_box: np.ndarray
    disjuncts: tuple[Disjunct, ...]

    def violated_at(self, x: np.ndarray, y: np.ndarray, tol: float = 0.0) -> np.ndarray:
        """Per row: is (x, y) in the box and in some disjunct?"""
        inside = np.all((x >= self.input_box[:, 0] - tol) & (x <= self.input_box[:, 1] + tol),
                        axis=1)
        hit = np.zeros(len(x), dtype=bool)
        for d in self.disjuncts:
            hit |= d.satisfied(x, y, tol)
        return inside & hit


@dataclass(frozen=True)
class Spec:
    """A union of queries over one network with ``n_x`` inputs and ``n_y`` outputs."""

    n_x: int
    n_y: int
    queries: tuple[Query, ...]
