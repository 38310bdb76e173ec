"""Inputs a query ties together (``(== A[0] X[0])``), fed from one product input.

A query over several networks usually gives them the same input: one network called twice on one
point, two networks compared on one point. Written as rows ``x_i - x_j <= 0`` and ``x_j - x_i <=
0`` of every disjunct, such a tie is invisible to the per-row bounds of branch and bound (each row
alone holds near the diagonal of every box), and the query times out. Fed from one product input
instead, the two copies see one variable and the tie disappears from the property: an exact
rewriting of the same set (x_j is x_i), not an enlargement. Only identity ties (coefficients +1
and -1, right-hand side 0, in every disjunct of every query) are used: anything else stays a row,
so the rewriting needs no arithmetic and no rounding.

:class:`Ties` maps the query's inputs to the reduced product inputs and back, and rewrites the
Spec over the reduced inputs (box of a tied group = the intersection of its members' boxes).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from checker.spec import Disjunct, Query, Spec

__all__ = ["Ties", "find_ties"]


@dataclass(frozen=True)
class Ties:
    """``rep[i]``: the reduced input that feeds input i of the query (n_x entries)."""

    rep: np.ndarray
    n_reduced: int

    def expand(self, x_reduced: np.ndarray) -> np.ndarray:
        """The query's inputs from the reduced ones."""
        return np.asarray(x_reduced, dtype=np.float64)[self.rep]

    def reduce_spec(self, spec: Spec) -> Spec | None:
        """The Spec over the reduced inputs; None if no query is left (no input satisfies the
        ties and boxes together, so the property cannot be violated)."""
        m = np.zeros((spec.n_x, self.n_reduced))
        m[np.arange(spec.n_x), self.rep] = 1.0
        queries = []
        for q in spec.queries:
            lo = np.full(self.n_reduced, -np.inf)
            hi = np.full(self.n_reduced, np.inf)
            np.maximum.at(lo, self.rep, q.input_box[:, 0])
            np.minimum.at(hi, self.rep, q.input_box[:, 1])
            if np.any(lo > hi):
                continue
            ds = []
            for d in q.disjuncts:
                a_x = d.a_x @ m                       # sums of 0/1 columns: exact
                keep = np.any(a_x != 0, axis=1) | np.any(d.a_y != 0, axis=1)
                if np.any(~keep & (d.b < 0)):          # a row 0 <= b < 0: the disjunct is empty
                    continue
                ds.append(Disjunct(a_x[keep], d.a_y[keep].copy(), d.b[keep].copy()))
            if ds:
                queries.append(Query(np.stack([lo, hi], axis=1), tuple(ds)))
        if not queries:
            return None
        return Spec(self.n_reduced, spec.n_y, tuple(queries))


def _tie_pairs(d: Disjunct) -> set[tuple[int, int]]:
    """Pairs (i, j), i < j, with both x_i - x_j <= 0 and x_j - x_i <= 0 among d's rows."""
    rows = set()
    for a_x, a_y, b in zip(d.a_x, d.a_y, d.b):
        nz = np.flatnonzero(a_x)
        if b == 0 and not a_y.any() and len(nz) == 2 and sorted(a_x[nz]) == [-1.0, 1.0]:
            rows.add((int(nz[a_x[nz] > 0][0]), int(nz[a_x[nz] < 0][0])))   # x_p - x_n <= 0
    return {(min(p, n), max(p, n)) for p, n in rows if (n, p) in rows}


def find_ties(spec: Spec) -> Ties | None:
    """The identity ties shared by every disjunct of every query, or None if there are none."""
    common: set[tuple[int, int]] | None = None
    for q in spec.queries:
        for d in q.disjuncts:
            pairs = _tie_pairs(d)
            common = pairs if common is None else common & pairs
    if not common:
        return None
    parent = list(range(spec.n_x))

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for i, j in sorted(common):
        ri, rj = root(i), root(j)
        parent[max(ri, rj)] = min(ri, rj)
    roots = [root(i) for i in range(spec.n_x)]
    order = {r: k for k, r in enumerate(sorted(set(roots)))}
    return Ties(np.array([order[r] for r in roots]), len(order))
