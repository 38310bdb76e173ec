"""Incomplete bounds on a ReLU DAG over batches of input boxes: interval and CROWN.

Paper step: the conformance query asks for the range of NN(x) - (a.x + b) over a box; this
module bounds any linear form ``A_x x + A_y N(x) + c`` from below over each box.

* ``interval`` (IBP): centre/radius propagation; sound because |W r| <= |W| r per row.
* CROWN (Zhang et al. 2018): every unstable ReLU (l < 0 < u) is enclosed by the lines
  ``alpha z <= relu(z) <= u (z - l) / (u - l)`` with alpha in [0, 1]; a backward pass through
  the DAG (skip connections = an :class:`Affine` with several parents, whose coefficient is
  accumulated into every parent) yields ``A_0 x + const <= form`` for every x in the box, and the
  box minimum of that linear function is ``const + A_0 c - |A_0| r``. Positive coefficients on a
  ReLU output take the lower line, negative ones the upper line, so each step is a valid lower
  bound. Pre-activation bounds of each ReLU are computed the same way (rows of the identity),
  intersected with IBP, and only for neurons IBP leaves unstable (the others are already exact).
* The joint input-output form folds ``A_x`` into ``A_0`` and ``A_y`` into the objective on the
  output node: the objective is linear in x and y, so no extra relaxation is needed.

Everything is float64 on the exact float64 weights read from the file. The float64 rounding of
these computations (relative ~1e-16 of the magnitudes involved) is covered by the float32 margin of
:func:`checker.float_margin.float32_error`, which is larger by eight orders of magnitude; see
``checker/verify.py``.

Glossary: ``pre[k]`` = (l, u), each (B, size), bounds of the input of ReLU node k; ``relax[k]`` =
(lower slope, upper slope, upper intercept) of ReLU node k.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from checker.crown_chain import crown_rows_chain, is_chain
from checker import smooth
from checker.io.onnx_graph import Affine, Network, Relu, Sigmoidal

__all__ = ["Bounds", "interval", "crown_pre", "relaxation", "backward", "linear_lower",
           "backward_alpha", "concretize_min", "unstable_count", "matmul_rows"]


@dataclass
class Bounds:
    """Pre-activation bounds of every ReLU node for a batch of boxes."""

    lo: np.ndarray                       # (B, n) input box lower ends
    hi: np.ndarray                       # (B, n)
    pre: dict[int, tuple[np.ndarray, np.ndarray]]
    # lin[k] = (al (B, size, n), cl (B, size), au, cu): al x + cl <= input of ReLU k <= au x + cu
    # on the box (chain networks only; None elsewhere). Valid on every sub-box, so children
    # concretize it on their own, smaller box (``crown_pre(known_lin=...)``).
    lin: dict[int, tuple[np.ndarray, ...]] | None = None

    def subset(self, idx: np.ndarray) -> "Bounds":
        """The bounds of boxes idx only."""
        return Bounds(self.lo[idx], self.hi[idx],
                      {k: (l[idx], u[idx]) for k, (l, u) in self.pre.items()},
                      None if self.lin is None else
                      {k: tuple(v[idx] for v in t) for k, t in self.lin.items()})


_ABS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _abs_t(w: np.ndarray) -> np.ndarray:
    """|w|.T, cached per weight array (kept in the cache, so its id is not reused)."""
    hit = _ABS.get(id(w))
    if hit is None or hit[0] is not w:
        hit = _ABS[id(w)] = (w, np.ascontiguousarray(np.abs(w).T))
    return hit[1]


def _affine_interval(node: Affine, vals: list) -> tuple[np.ndarray, np.ndarray]:
    """Interval of an affine node from the intervals of its parents (centre/radius form)."""
    c = node.bias[None, :]
    r = 0.0
    for p, w in zip(node.parents, node.weights):
        lo, hi = vals[p]
        c = c + (0.5 * (lo + hi)) @ w.T
        r = r + (0.5 * (hi - lo)) @ _abs_t(w)
    return c - r, c + r


def interval(net: Network, lo: np.ndarray, hi: np.ndarray) -> list:
    """IBP: (l, u) of every node's output for boxes lo, hi (B, n)."""
    vals: list = [(lo, hi)]
    for node in net.nodes[1:]:
        if isinstance(node, Relu):
            l, u = vals[node.parent]
            vals.append((np.maximum(l, 0.0), np.maximum(u, 0.0)))
        elif isinstance(node, Sigmoidal):          # monotone increasing
            l, u = vals[node.parent]
            vals.append((node.f(l), node.f(u)))
        else:
            vals.append(_affine_interval(node, vals))
    return vals


def relaxation(l: np.ndarray, u: np.ndarray, alpha: np.ndarray | None = None):
    """(lower slope, upper slope, upper intercept) of relu on [l, u], elementwise.

    Stable active: identity; stable inactive: zero; unstable: chord above, alpha z below
    (alpha defaults to CROWN's adaptive choice 1 if u >= -l else 0).
    """
    act = l >= 0.0
    unst = (l < 0.0) & (u > 0.0)
    denom = np.where(unst, u - l, 1.0)
    up_s = np.where(act, 1.0, np.where(unst, u / denom, 0.0))
    up_t = np.where(unst, -l * u / denom, 0.0)
    if alpha is None:
        alpha = (u >= -l).astype(np.float64)
    lo_s = np.where(act, 1.0, np.where(unst, alpha, 0.0))
    return lo_s, up_s, up_t


def _rowdot(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """sum_j a[b, m, j] v[b, j] for a of shape (m, j) or (B, m, j); v (B, j)."""
    if a.ndim == 2:
        return v @ a.T
    return np.einsum("bmj,bj->bm", a, v)


def matmul_rows(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """(..., m, k) @ (k, n) as one BLAS call."""
    return (a.reshape(-1, a.shape[-1]) @ w).reshape(a.shape[:-1] + (w.shape[1],))


def _relax_entry(l: np.ndarray, u: np.ndarray, alive: bool = True) -> tuple:
    """relaxation(l, u), the columns unstable in some box, and each box's non-dead columns."""
    lo_s, up_s, up_t = relaxation(l, u)
    alive = [np.nonzero(row > 0.0)[0] for row in up_s] if alive else None
    return lo_s, up_s, up_t, np.nonzero(np.any((l < 0.0) & (u > 0.0), axis=0))[0], alive


def backward(net: Network, start: int, coef: np.ndarray | None, relax: dict, batch: int,
             keep: bool = False, acc: dict | None = None, const: np.ndarray | None = None):
    """Backward linear relaxation from node ``start`` with objective rows ``coef``.

    coef: (m, size) or (B, m, size) on node ``start``; or coef None and ``acc``/``const`` the
    coefficients already propagated to nodes below ``start``. Returns (A_0 (B, m, n), const
    (B, m)[, coefficients of each ReLU output when keep]) with coef @ node_start(x) >=
    A_0 x + const on each box. ``relax[k]`` is a :func:`_relax_entry`. At a ReLU, stable columns
    have equal lower and upper slopes, so only the unstable columns need the sign split.
    """
    if acc is None:
        acc = {start: coef}
        const = np.zeros((batch, coef.shape[-2]))
    m = const.shape[-1]
    kept: dict[int, np.ndarray] = {}
    for k in range(start, 0, -1):
        a = acc.pop(k, None)
        if a is None:
            continue
        node = net.nodes[k]
        if isinstance(node, Affine):
            const = _affine_back(node, a, acc, const)
            continue
        if keep:
            kept[k] = a
        if isinstance(node, Sigmoidal):
            slope, b_lo, b_up = relax[k]
            pos = np.maximum(a, 0.0)
            const = const + _rowdot(pos, b_lo) + _rowdot(a - pos, b_up)
            nxt = a * slope[:, None, :]
            acc[node.parent] = acc[node.parent] + nxt if node.parent in acc else nxt
            continue
        lo_s, up_s, up_t, ucols = relax[k][:4]
        nxt = a * up_s[:, None, :]
        if ucols.size:
            au = a[..., ucols]
            pos = np.maximum(au, 0.0)
            nxt[..., ucols] += pos * (lo_s[:, ucols] - up_s[:, ucols])[:, None, :]
            const = const + _rowdot(au - pos, up_t[:, ucols])
        p = node.parent
        acc[p] = acc[p] + nxt if p in acc else nxt
    a0 = acc.get(0, np.zeros((m, net.n_inputs)))
    a0 = np.broadcast_to(a0, (batch,) + a0.shape[-2:])
    const = np.broadcast_to(const, (batch, m))
    return (a0, const, kept) if keep else (a0, const)


def concretize_min(a0: np.ndarray, const: np.ndarray, lo: np.ndarray, hi: np.ndarray):
    """min over each box of a0 x + const: const + a0 c - |a0| r."""
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    return const + np.einsum("bmn,bn->bm", a0, c) - np.einsum("bmn,bn->bm", np.abs(a0), r)


def _support_map(net: Network) -> list:
    """Per node: the ReLU whose non-dead neurons hold its nonzero backward coefficients.

    A ReLU node maps to itself; an affine node read only by one ReLU maps to that ReLU (a dead
    neuron passes nothing back); anything else (the input, shared nodes) to None = all columns.
    """
    readers: dict[int, list[int]] = {}
    for k, node in enumerate(net.nodes[1:], start=1):
        for p in (node.parents if isinstance(node, Affine) else [node.parent]):
            readers.setdefault(p, []).append(k)
    out: list = []
    for k, node in enumerate(net.nodes):
        rd = readers.get(k, [])
        if isinstance(node, Relu):
            out.append(k)
        elif k != 0 and len(rd) == 1 and isinstance(net.nodes[rd[0]], Relu):
            out.append(rd[0])
        else:
            out.append(None)
    return out


def _crown_rows(net: Network, p: int, l, u, relax: dict, lo, hi):
    """Tighten (l, u) of node p by CROWN, for each box's unstable neurons only (any DAG).

    Work per box: rows +e_i / -e_i for its unstable neurons i of node p; the backward pass keeps
    only the columns of neurons that are not dead (u <= 0) in that box, because a dead ReLU has
    zero slopes and passes a zero coefficient (on these networks ~90 % of the 256-wide layers
    are dead on a branch-and-bound box, so the products shrink by two orders of magnitude).
    Each row is an exact CROWN bound with the box's own relaxation."""
    unst = (l < 0.0) & (u > 0.0)
    if not unst.any():
        return l, u
    l, u = l.copy(), u.copy()
    n = net.n_inputs
    c, r = 0.5 * (lo + hi), 0.5 * (hi - lo)
    sup_of = _support_map(net)
    for b in np.nonzero(unst.any(axis=1))[0]:
        rows = np.nonzero(unst[b])[0]

        def support(k: int):
            """Columns of node k that can carry a nonzero coefficient (None = all)."""
            j = sup_of[k]
            return None if j is None else relax[j][4][b]

        node = net.nodes[p]
        acc: dict[int, np.ndarray] = {}
        for q, w in zip(node.parents, node.weights):
            cols = support(q)
            wq = w[rows] if cols is None else w[rows][:, cols]
            acc[q] = np.concatenate([wq, -wq])
        const = np.concatenate([node.bias[rows], -node.bias[rows]])
        for k in range(p - 1, 0, -1):
            a = acc.pop(k, None)
            if a is None:
                continue
            nd = net.nodes[k]
            sk = support(k)
            if isinstance(nd, Affine):
                const = const + a @ (nd.bias if sk is None else nd.bias[sk])
                for q, w in zip(nd.parents, nd.weights):
                    wk = w if sk is None else w[sk]
                    sq = support(q)
                    contrib = a @ (wk if sq is None else wk[:, sq])
                    acc[q] = acc[q] + contrib if q in acc else contrib
                continue
            if isinstance(nd, Sigmoidal):
                slope, b_lo, b_up = (v[b] if sk is None else v[b, sk] for v in relax[k])
                pos = np.maximum(a, 0.0)
                nxt = a * slope
                const = const + pos @ b_lo + (a - pos) @ b_up
            else:
                lo_s, up_s, up_t = (v[b, sk] for v in relax[k][:3])
                pos = np.maximum(a, 0.0)
                nxt = a * up_s + pos * (lo_s - up_s)
                const = const + (a - pos) @ up_t
            sq = support(nd.parent)
            if sup_of[nd.parent] != k:        # parent shared or the input: back to its support
                full = np.zeros((a.shape[0], net.nodes[nd.parent].size if nd.parent else n))
                full[:, slice(None) if sk is None else sk] = nxt
                nxt = full if sq is None else full[:, sq]
            acc[nd.parent] = acc[nd.parent] + nxt if nd.parent in acc else nxt
        a0 = acc.get(0, np.zeros((2 * rows.size, n)))
        bnd = const + a0 @ c[b] - np.abs(a0) @ r[b]
        l[b, rows] = np.maximum(l[b, rows], bnd[:rows.size])
        u[b, rows] = np.minimum(u[b, rows], -bnd[rows.size:])
    return l, np.maximum(u, l)          # float noise on a point box


def _lin_concretize(lin: tuple, lo: np.ndarray, hi: np.ndarray):
    """(min of the lower line, max of the upper line) of lin = (al, cl, au, cu) over each box."""
    al, cl, au, cu = lin
    c, r = (0.5 * (lo + hi))[:, :, None], (0.5 * (hi - lo))[:, :, None]
    lmin = cl + np.matmul(al, c)[..., 0] - np.matmul(np.abs(al), r)[..., 0]
    umax = cu + np.matmul(au, c)[..., 0] + np.matmul(np.abs(au), r)[..., 0]
    return lmin, umax


def crown_pre(net: Network, lo: np.ndarray, hi: np.ndarray, known: dict | None = None,
              tighten: bool = True, known_lin: dict | None = None) -> Bounds:
    """CROWN pre-activation bounds of every ReLU node for boxes lo, hi (B, n).

    Per layer, the bounds are the intersection of IBP, ``known`` and ``known_lin`` concretized
    on each box, then CROWN (backward) for the neurons that are still unstable (skipped when not
    ``tighten``: the others alone, looser but still valid bounds, used to score trial splits).
    ``known`` / ``known_lin`` hold valid bounds (constant / linear in x) of the same ReLUs on
    boxes containing these (the parent box in branch and bound): intersecting them keeps the
    bounds monotone under splitting (CROWN's adaptive slopes alone are not monotone), and a
    parent's linear bound concretized on a half box often makes a neuron stable with no
    backward pass at all. On chain networks the result carries ``lin`` for the children: per
    neuron the CROWN line of this box where it gave the bound, else the inherited line, else
    the constant l / u (all valid on the box).
    """
    vals: list = [(lo, hi)]
    pre: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    relax: dict = {}
    chain = is_chain(net)
    rows = crown_rows_chain if chain else _crown_rows   # same bounds, batched
    lin: dict | None = {} if chain else None
    batch, n = lo.shape
    for k, node in enumerate(net.nodes[1:], start=1):
        if isinstance(node, Affine):
            vals.append(_affine_interval(node, vals))
            continue
        p = node.parent
        l, u = vals[p]
        if known is not None:
            l, u = np.maximum(l, known[k][0]), np.minimum(u, known[k][1])
        pnode = net.nodes[p]
        deep = isinstance(pnode, Affine) and any(q != 0 for q in pnode.parents)
        lk = None
        if lin is not None and deep:
            if known_lin is not None and k in known_lin:
                # copied only where CROWN rows will overwrite lines in place
                lk = tuple(np.array(v) if tighten else v for v in known_lin[k])
                lmin, umax = _lin_concretize(lk, lo, hi)
                l, u = np.maximum(l, lmin), np.minimum(u, umax)
            else:
                z = np.zeros((batch, node.size, n))
                lk = (z, l.copy(), z.copy(), u.copy())
        u = np.maximum(u, l)
        if tighten and deep:
            if chain:
                l, u = rows(net, p, l, u, relax, lo, hi, lk)
            else:
                l, u = rows(net, p, l, u, relax, lo, hi)
        vals[p] = (l, u)
        pre[k] = (l, u)
        if lk is not None:
            lin[k] = lk
        if isinstance(node, Sigmoidal):
            relax[k] = smooth.relaxation(node.kind, l, u) if tighten else None
            vals.append((node.f(l), node.f(u)))
            continue
        relax[k] = _relax_entry(l, u, rows is _crown_rows) if tighten else None
        vals.append((np.maximum(l, 0.0), np.maximum(u, 0.0)))
    return Bounds(lo, hi, pre, lin)


def linear_lower(net: Network, bounds: Bounds, a_x: np.ndarray, a_y: np.ndarray,
                 c: np.ndarray, alphas: dict | None = None):
    """Lower bounds (B, m) of rows a_x x + a_y N(x) + c over each box, and their A_0 (B, m, n).

    a_x (m, n), a_y (m, n_out), c (m,); alphas[k] (B, m, size) optional lower slopes per row
    (ReLU networks only).
    """
    if alphas is not None and net.has_smooth():
        raise ValueError("alpha slopes are defined for ReLU networks only")
    batch = bounds.lo.shape[0]
    if alphas is None:
        relax = {k: smooth.relaxation(net.nodes[k].kind, l, u)
                 if isinstance(net.nodes[k], Sigmoidal) else _relax_entry(l, u, False)
                 for k, (l, u) in bounds.pre.items()}
        a0, const = backward(net, net.output_node, a_y, relax, batch)
    else:
        a0, const = backward_alpha(net, bounds, a_y, alphas)[:2]
    a0 = a0 + a_x[None]
    const = const + c[None]
    return concretize_min(a0, const, bounds.lo, bounds.hi), a0


def backward_alpha(net: Network, bounds: Bounds, a_y: np.ndarray, alphas: dict,
                   extra: dict | None = None):
    """Backward pass with per-row lower slopes alphas[k] (B, m, size); returns a0, const, kept.

    extra[k] (B, m, size), optional: a term added to node k's coefficient when the pass reaches
    it (the split multipliers of :mod:`checker.relu_split`)."""
    batch, m = bounds.lo.shape[0], a_y.shape[0]
    acc: dict[int, np.ndarray] = {net.output_node: a_y}
    const = np.zeros((batch, m))
    kept: dict[int, np.ndarray] = {}
    for k in range(net.output_node, 0, -1):
        a = acc.pop(k, None)
        if extra is not None and k in extra:
            a = extra[k] if a is None else a + extra[k]
        if a is None:
            continue
        node = net.nodes[k]
        if isinstance(node, Affine):
            const = _affine_back(node, a, acc, const)
            continue
        kept[k] = a
        l, u = bounds.pre[k]
        lo_s, up_s, up_t = relaxation(l, u)
        unst = ((l < 0.0) & (u > 0.0))[:, None, :]
        lo_s = np.where(unst, alphas[k], lo_s[:, None, :])
        pos, neg = np.maximum(a, 0.0), np.minimum(a, 0.0)
        nxt = pos * lo_s + neg * up_s[:, None, :]
        const = const + _rowdot(neg, up_t)
        acc[node.parent] = acc[node.parent] + nxt if node.parent in acc else nxt
    a0 = np.broadcast_to(acc.get(0, np.zeros((m, net.n_inputs))), (batch, m, net.n_inputs))
    return a0, const, kept


def _affine_back(node: Affine, a: np.ndarray, acc: dict, const: np.ndarray) -> np.ndarray:
    """Coefficients a on an affine node's output passed on to its parents (added into acc);
    returns const plus a's product with the bias."""
    for p, w in zip(node.parents, node.weights):
        contrib = matmul_rows(a, w)
        acc[p] = acc[p] + contrib if p in acc else contrib
    return const + a @ node.bias


def unstable_count(bounds: Bounds) -> np.ndarray:
    """Number of unstable ReLUs per box (B,)."""
    total = np.zeros(bounds.lo.shape[0], dtype=np.int64)
    for l, u in bounds.pre.values():
        total += np.sum((l < 0.0) & (u > 0.0), axis=1)
    return total
