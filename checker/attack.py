"""Cell-projected PGD: the counterexample search for narrow violations.

Plain PGD from random starts over the whole box tends to fall into the same basin: on ACAS Xu
property 2 (network 1_5) 4096 starts all end on one plateau at margin +5.4e-4, while the
violation (margin down to -3e-4) covers about 1e-7 of the box. Projecting each run onto a cell
of a k^n grid of the box keeps the runs apart: every cell is searched by its own starts, so a
basin that the whole-box landscape drains away from is still reached from the cells around it
(the same idea as an input-split attack, without any bounds).

Each round uses a finer grid (and fresh random starts), so calling :func:`cell_attack` with a
growing ``round_no`` explores more cells; with many inputs (``k^n`` too large even for k = 2),
each start gets a random cell of side 1/2 instead.

The loss is a smooth maximum (log-sum-exp) over the rows of each disjunct and the minimum over
the disjuncts, with the temperature annealed to the scale of the row values; the step is a sign
step relative to the cell's width, annealed from 10 % to 0.1 %. Nothing found here is believed:
candidates go through :mod:`checker.confirm` (onnxruntime on the original file).
"""
from __future__ import annotations

import time

import numpy as np

from checker.falsify import margins, stack_rows, vjp
from checker.io.onnx_graph import Affine, Network
from checker.spec import Query

__all__ = ["cell_attack", "grid_side", "round_points"]


def grid_side(n: int, points: int, round_no: int) -> int:
    """Cells per dimension of round ``round_no``: 2, 3, 4, ... capped so k^n <= points."""
    k = 2 + round_no
    while k > 1 and k ** n > points:
        k -= 1
    return k


def _cells(lo: np.ndarray, hi: np.ndarray, k: int, count: int,
           rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(count, n) lower and upper corners of cells of a k^n grid (all of them in turn when
    count >= k^n, else random ones; k = 1 means random half-width cells)."""
    n = lo.size
    width = hi - lo
    if k >= 2 and k ** n <= count:
        idx = np.arange(count) % (k ** n)
        pos = (idx[:, None] // k ** np.arange(n)[None]) % k
        side = width / k
        clo = lo + pos * side
        return clo, np.minimum(clo + side, hi)
    frac = 0.5 if k < 2 else 1.0 / k
    pos = rng.random((count, n)) * (1.0 - frac)
    clo = lo + pos * width
    return clo, np.minimum(clo + frac * width, hi)


def _loss_grad(net: Network, ax, ay, b, owner, nd, x, temp):
    """Smooth margin (N,) and its gradient (N, n): min over disjuncts of a soft max of rows."""
    vals = net.evaluate_all(x)
    rows = x @ ax.T + vals[-1] @ ay.T - b
    loss = np.full(len(x), np.inf)
    gy = np.zeros((len(x), ay.shape[1]))
    gx = np.zeros_like(x)
    for k in range(nd):
        idx = owner == k
        if not idx.any():
            continue
        r = rows[:, idx]
        top = r.max(axis=1, keepdims=True)
        e = np.exp((r - top) / temp[:, None])
        w = e / e.sum(axis=1, keepdims=True)
        lk = top[:, 0] + temp * np.log(e.sum(axis=1))
        take = lk < loss
        loss = np.where(take, lk, loss)
        gy[take] = (w @ ay[idx])[take]
        gx[take] = (w @ ax[idx])[take]
    return loss, gx + vjp(net, vals, gy)


_ROUND_MACS = 4.5e9      # multiply-adds of one round's forward passes (~1-3 s in numpy)


def round_points(net: Network, points: int, steps: int) -> int:
    """Starting points of a round: ``points``, fewer where the network is large, so that a
    round costs about ``_ROUND_MACS`` multiply-adds (ACAS Xu: 13k per pass, 8192 points)."""
    macs = sum(w.size for node in net.nodes[1:] if isinstance(node, Affine)
               for w in node.weights)
    return int(max(16, min(points, _ROUND_MACS // max(macs * steps, 1))))


def cell_attack(net: Network, query: Query, rng: np.random.Generator, round_no: int,
                points: int = 8192, steps: int = 60, deadline: float = np.inf) -> np.ndarray:
    """One round of cell-projected PGD; returns up to 16 candidates (K, n), best first.

    The round stops early at ``deadline`` (time.monotonic()) or once a point violates."""
    points = round_points(net, points, steps)
    ax, ay, b, owner = stack_rows(query)
    nd = len(query.disjuncts)
    lo, hi = (np.asarray(v, dtype=np.float64) for v in (query.input_box[:, 0],
                                                         query.input_box[:, 1]))
    n = lo.size
    k = grid_side(n, points, round_no)
    clo, chi = _cells(lo, hi, k, points, rng)
    x = clo + rng.random(clo.shape) * (chi - clo)
    width = chi - clo
    best_x, best_m = x.copy(), margins(net, query, x)
    scale = np.maximum(np.abs(best_m), 1e-12)
    for t in range(steps):
        frac = t / max(steps - 1, 1)
        temp = scale * 0.1 * (0.01 ** frac)
        _, g = _loss_grad(net, ax, ay, b, owner, nd, x, temp)
        x = np.clip(x - width * (0.1 * 0.01 ** frac) * np.sign(g), clo, chi)
        m = margins(net, query, x)
        better = m < best_m
        best_x[better], best_m[better] = x[better], m[better]
        if (best_m <= 0.0).any() or time.monotonic() > deadline:
            break
    order = np.argsort(best_m)[:16]
    return best_x[order]
