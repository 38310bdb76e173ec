"""Falsifier: random and corner sampling plus PGD on the property margin.

For a :class:`checker.spec.Query` the *margin* of a point is

    margin(x) = min over disjuncts d of  max over rows i of d  (A_x x + A_y N(x) - b)_i

and x violates the query iff margin(x) <= 0 (all rows of some disjunct hold). Sampling finds
easy violations; projected sign-gradient descent on the margin (the gradient of the active row,
by backpropagation through the ReLU DAG in numpy float64) finds the narrow ones. Nothing found
here is believed: :mod:`checker.confirm` re-runs every candidate in onnxruntime.
"""
from __future__ import annotations

import time

import numpy as np

from checker.io.onnx_graph import Affine, Network, Relu, Sigmoidal
from checker.spec import Query

__all__ = ["margins", "margin_and_grad", "falsify", "local_descent", "stack_rows", "vjp"]


def stack_rows(query: Query):
    """All disjunct rows stacked: (a_x (M, n), a_y (M, n_out), b (M,), disjunct id (M,))."""
    ax = np.concatenate([d.a_x for d in query.disjuncts]).astype(np.float64)
    ay = np.concatenate([d.a_y for d in query.disjuncts]).astype(np.float64)
    b = np.concatenate([d.b for d in query.disjuncts]).astype(np.float64)
    owner = np.concatenate([np.full(len(d.b), k) for k, d in enumerate(query.disjuncts)])
    return ax, ay, b, owner


def _disjunct_max(rows: np.ndarray, owner: np.ndarray, n_disj: int) -> np.ndarray:
    """(N, M) row values -> (N, n_disj) max over each disjunct's rows.

    A disjunct without rows holds everywhere (an empty conjunction): its max is -inf.
    """
    out = np.full((rows.shape[0], n_disj), -np.inf)
    for k in range(n_disj):
        out[:, k] = rows[:, owner == k].max(axis=1, initial=-np.inf)
    return out


def margins(net: Network, query: Query, x: np.ndarray) -> np.ndarray:
    """margin(x) per row of x (N, n); <= 0 means violated (float64 model)."""
    ax, ay, b, owner = stack_rows(query)
    rows = x @ ax.T + net.evaluate(x) @ ay.T - b
    return _disjunct_max(rows, owner, len(query.disjuncts)).min(axis=1)


def vjp(net: Network, vals: list, v: np.ndarray) -> np.ndarray:
    """v (N, n_out) -> v^T dN/dx (N, n) at the points of ``vals``."""
    grads: dict[int, np.ndarray] = {net.output_node: v}
    for k in range(net.output_node, 0, -1):
        g = grads.pop(k, None)
        if g is None:
            continue
        node = net.nodes[k]
        if isinstance(node, Affine):
            parts = [(p, g @ w) for p, w in zip(node.parents, node.weights)]
        elif isinstance(node, Sigmoidal):
            parts = [(node.parent, g * node.df(vals[node.parent]))]
        else:
            parts = [(node.parent, g * (vals[node.parent] > 0.0))]
        for p, gp in parts:
            grads[p] = grads[p] + gp if p in grads else gp
    return grads.get(0, np.zeros_like(vals[0]))


def margin_and_grad(net: Network, query: Query, x: np.ndarray):
    """(margin (N,), d margin / dx (N, n)) through the active row of the active disjunct."""
    ax, ay, b, owner = stack_rows(query)
    vals = net.evaluate_all(x)
    rows = x @ ax.T + vals[-1] @ ay.T - b
    nd = len(query.disjuncts)
    best_row = np.zeros((x.shape[0], nd), dtype=np.int64)
    dmax = np.full((x.shape[0], nd), -np.inf)
    for k in range(nd):
        idx = np.nonzero(owner == k)[0]
        if idx.size == 0:              # holds everywhere: margin -inf, no gradient to follow
            best_row[:, k] = -1
            continue
        j = rows[:, idx].argmax(axis=1)
        best_row[:, k] = idx[j]
        dmax[:, k] = rows[np.arange(len(x)), idx[j]]
    kd = dmax.argmin(axis=1)
    r = best_row[np.arange(len(x)), kd]
    if np.any(r < 0):
        return dmax[np.arange(len(x)), kd], np.zeros_like(x)
    grad = ax[r] + vjp(net, vals, ay[r])
    return dmax[np.arange(len(x)), kd], grad


def local_descent(net: Network, query: Query, x: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Sign-gradient descent on the margin from each point x[i] inside its own box
    [lo[i], hi[i]] (all (N, n)); returns the best point of each run and its margin.

    The step starts at a quarter of the box's width and halves each step, so a run can cross
    half its box and ends at 1/2^(steps+2) of it. Runs stop once one of them violates.
    """
    width = hi - lo
    cur = x.copy()
    best_x, best_m = x.copy(), margins(net, query, x)
    for t in range(steps):
        if (best_m <= 0.0).any():
            break
        m, g = margin_and_grad(net, query, cur)
        better = m < best_m
        best_x[better], best_m[better] = cur[better], m[better]
        cur = np.clip(cur - width * (0.25 * 0.5 ** t) * np.sign(g), lo, hi)
    if steps and not (best_m <= 0.0).any():
        m = margins(net, query, cur)
        better = m < best_m
        best_x[better], best_m[better] = cur[better], m[better]
    return best_x, best_m


_CHUNK = 1 << 14          # sample points evaluated at a time: memory stays ~chunk x widths


def _best(keep: int, x_best: np.ndarray, m_best: np.ndarray, x: np.ndarray,
          m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The ``keep`` points of lowest margin among the kept ones and the new ones (stable: of
    equal margins the earlier point stays first)."""
    xs, ms = np.concatenate([x_best, x]), np.concatenate([m_best, m])
    order = np.argsort(ms, kind="stable")[:keep]
    return xs[order], ms[order]


def falsify(net: Network, query: Query, rng: np.random.Generator, samples: int, steps: int,
            restarts: int, box: np.ndarray | None = None,
            deadline: float | None = None) -> np.ndarray:
    """Candidate points (K, n) sorted by margin, most violating first (may be non-violating).

    The random samples are drawn and evaluated in chunks of :data:`_CHUNK` (the same stream
    as one draw), keeping only the best ``restarts``: memory does not grow with ``samples``.
    Past ``deadline`` (``time.monotonic()``) sampling and PGD stop with the best points so far,
    so a huge ``samples`` or ``steps`` never outlasts the time budget."""
    box = query.input_box if box is None else box
    lo, hi = box[:, 0], box[:, 1]
    n = len(lo)
    keep = max(restarts, 1)

    def late() -> bool:
        return deadline is not None and time.monotonic() > deadline

    pts = [0.5 * (lo + hi)[None]]
    if n <= 10:
        corners = (np.arange(2 ** n)[:, None] >> np.arange(n)[None]) & 1
        pts.append(np.where(corners == 1, hi, lo))
    x0 = np.concatenate(pts)
    xb, mb = _best(keep, np.empty((0, n)), np.empty(0), x0, margins(net, query, x0))
    left = samples
    while left > 0 and not late():
        k = min(left, _CHUNK)
        xs = lo + rng.random((k, n)) * (hi - lo)
        xb, mb = _best(keep, xb, mb, xs, margins(net, query, xs))
        left -= k
    if steps == 0 or np.any(mb <= 0) or late():
        return xb
    cur = xb[:restarts].copy()
    width = hi - lo
    for t in range(steps):
        m, g = margin_and_grad(net, query, cur)
        if t:                       # cur after step t-1 (the start is kept already)
            xb, mb = _best(keep, xb, mb, cur, m)
        if late():
            return xb
        step = width * (0.1 * (1.0 - t / steps) + 0.002)
        cur = np.clip(cur - step * np.sign(g), lo, hi)
    return _best(keep, xb, mb, cur, margins(net, query, cur))[0]
