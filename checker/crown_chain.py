"""CROWN pre-activation rows for a plain chain of Affine/Relu layers, batched over boxes.

Same bound as :func:`checker.bounds._crown_rows` (which loops over boxes in Python), computed
for many boxes at once: per box, only its unstable neurons of the target layer are rows and only
its non-dead neurons (u > 0) of each lower ReLU are columns. Boxes differ in those counts, so
each is padded to the largest count in its group; padded columns carry relaxation slopes 0 and
intercept 0 (a dead ReLU: relu(z) = 0 on the box), so they pass a zero coefficient and add
nothing to the constant, and padded rows are discarded. Every real row is therefore exactly the
CROWN bound with the box's own relaxation (sound by the argument in :mod:`checker.bounds`).

Used only when the network is a chain (node k reads node k-1 alone); other DAGs take the
general per-box path.
"""
from __future__ import annotations

import numpy as np

from checker.io.onnx_graph import Affine, Network, Relu

__all__ = ["is_chain", "crown_rows_chain"]

_GROUP_ELEMS = 3_000_000      # cap on (boxes x rows x columns) of one padded group


def is_chain(net: Network) -> bool:
    """Does every node after the input read exactly the node before it?"""
    if len(net.nodes) < 2 or not isinstance(net.nodes[1], Affine):
        return False
    for k, node in enumerate(net.nodes[1:], start=1):
        parents = node.parents if isinstance(node, Affine) else [node.parent]
        if list(parents) != [k - 1]:
            return False
        if isinstance(node, Relu) == isinstance(net.nodes[k - 1], Relu) and k > 1:
            return False
    return True


def _padded(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(B, C) column indices of the True entries of each row, padded with 0, and validity."""
    cnt = mask.sum(axis=1)
    width = max(int(cnt.max()), 1)
    order = np.argsort(~mask, axis=1, kind="stable")[:, :width]
    valid = np.arange(width)[None, :] < cnt[:, None]
    return np.where(valid, order, 0), valid


def _padded_split(up_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Like :func:`_padded` for the non-dead columns (up_s > 0) of a ReLU, ordered unstable
    (0 < up_s < 1) first; also the largest unstable count U, so that every unstable column of
    every box lies in the first U padded columns."""
    alive = up_s > 0.0
    unst = alive & (up_s < 1.0)
    cnt = alive.sum(axis=1)
    width = max(int(cnt.max()), 1)
    key = np.where(unst, 0, np.where(alive, 1, 2))
    order = np.argsort(key, axis=1, kind="stable")[:, :width]
    valid = np.arange(width)[None, :] < cnt[:, None]
    return np.where(valid, order, 0), valid, int(unst.sum(axis=1).max())


def _gather(v: np.ndarray, idx: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """v[b, idx[b, c]] with padded entries set to 0."""
    return np.where(valid, np.take_along_axis(v, idx, axis=1), 0.0)


def crown_rows_chain(net: Network, p: int, l: np.ndarray, u: np.ndarray, relax: dict,
                     lo: np.ndarray, hi: np.ndarray, lin: tuple | None = None):
    """Tighten (l, u) (B, size) of affine node p by CROWN on each box's unstable neurons.

    lin = (al, cl, au, cu), optional, updated in place: a neuron whose CROWN bound improves on
    (l, u) gets its CROWN line (valid on the box, so on every sub-box)."""
    unst = (l < 0.0) & (u > 0.0)
    boxes = np.nonzero(unst.any(axis=1))[0]
    if boxes.size == 0:
        return l, u
    l, u = l.copy(), u.copy()
    cnt = unst[boxes].sum(axis=1)
    boxes = boxes[np.argsort(cnt, kind="stable")]          # similar sizes share a group
    cmax = max(net.nodes[k].size for k in range(1, p))
    start = 0
    while start < boxes.size:
        rmax = int(unst[boxes[start]].sum())
        stop = start + 1
        while stop < boxes.size:
            r = int(unst[boxes[stop]].sum())
            if (stop + 1 - start) * 2 * max(r, rmax) * cmax > _GROUP_ELEMS:
                break
            stop += 1
        _group(net, p, l, u, unst, relax, lo, hi, boxes[start:stop], lin)
        start = stop
    return l, np.maximum(u, l)          # float noise on a point box


def _group(net, p, l, u, unst, relax, lo, hi, g, lin=None):
    """Bounds of the unstable neurons of node p for boxes g (in place in l, u)."""
    bsz = g.size
    rows, rvalid = _padded(unst[g])                               # (G, R)
    cols, cvalid, slopes, n_unst = {}, {}, {}, {}
    for k in range(p - 1, 0, -1):
        if isinstance(net.nodes[k], Relu):
            lo_s, up_s, up_t = (v[g] for v in relax[k][:3])
            cols[k], cvalid[k], n_unst[k] = _padded_split(up_s)
            slopes[k] = tuple(_gather(v, cols[k], cvalid[k]) for v in (lo_s, up_s, up_t))
    node = net.nodes[p]
    q = node.parents[0]                                            # a ReLU (p > 1)
    w = node.weights[0][rows[:, :, None], cols[q][:, None, :]]     # (G, R, Cq)
    a = np.concatenate([w, -w], axis=1)
    bias = node.bias[rows]
    const = np.concatenate([bias, -bias], axis=1)
    k = q
    while True:
        lo_s, up_s, up_t = slopes[k]
        # stable (active) columns: lower = upper slope 1, intercept 0, so the sign split is
        # needed only on the first n_unst[k] padded columns, where every unstable one lies
        nxt = a * up_s[:, None, :]
        nu = n_unst[k]
        if nu:
            au = a[..., :nu]
            pos = np.maximum(au, 0.0)
            nxt[..., :nu] += pos * (lo_s[:, :nu] - up_s[:, :nu])[:, None, :]
            const = const + np.matmul(au - pos, up_t[:, :nu, None])[..., 0]
        aff = net.nodes[k - 1]                                     # affine feeding ReLU k
        bias_k = _gather(np.broadcast_to(aff.bias, (bsz, aff.size)), cols[k], cvalid[k])
        const = const + np.matmul(nxt, bias_k[:, :, None])[..., 0]
        wk = aff.weights[0]
        if k - 1 == 1:                                             # reads the input
            a = np.matmul(nxt, wk[cols[k]])                        # (G, 2R, n)
            break
        j = k - 2                                                  # the ReLU below
        a = np.matmul(nxt, wk[cols[k][:, :, None], cols[j][:, None, :]])   # (G, Ck, Cj)
        k = j
    c, r = 0.5 * (lo[g] + hi[g]), 0.5 * (hi[g] - lo[g])
    bnd = const + np.einsum("brn,bn->br", a, c) - np.einsum("brn,bn->br", np.abs(a), r)
    nr = rows.shape[1]
    bi, ri = np.nonzero(rvalid)
    box, neuron = g[bi], rows[bi, ri]
    new_l, new_u = bnd[bi, ri], -bnd[bi, nr + ri]
    if lin is not None:
        al, cl, au, cu = lin
        better = new_l > l[box, neuron]
        al[box[better], neuron[better]] = a[bi[better], ri[better]]
        cl[box[better], neuron[better]] = const[bi[better], ri[better]]
        better = new_u < u[box, neuron]
        au[box[better], neuron[better]] = -a[bi[better], nr + ri[better]]
        cu[box[better], neuron[better]] = -const[bi[better], nr + ri[better]]
    l[box, neuron] = np.maximum(l[box, neuron], new_l)
    u[box, neuron] = np.minimum(u[box, neuron], new_u)
