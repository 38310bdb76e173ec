"""The float32 margin an 'unsat' must clear (issue 3, point 5).

Bounds are computed in float64 on the exact float64 values of the file's float32 weights;
onnxruntime evaluates in float32. :func:`float32_error` bounds, per property row and box, how far
float32 inference can be from the exact network, so that a row whose exact lower bound exceeds
that amount (times ``VerifyOptions.float_safety``) cannot be satisfied by any float32 inference
in the box either.
"""
from __future__ import annotations

import numpy as np

from checker.bounds import Bounds, matmul_rows
from checker.io.onnx_graph import Network, Relu

__all__ = ["float32_error"]

_F32_U = 2.0 ** -24          # unit roundoff of float32


def float32_error(net: Network, bounds: Bounds, a_y: np.ndarray) -> np.ndarray:
    """Bound (B, m) on |a_y (float32 inference - exact N(x))| for x in each box.

    Forward error analysis (Higham, Thm 3.5): a float32 dot product of length n plus a bias is
    within delta_k = gamma_{n+1} (|W| |h| + |b|) of the exact one, gamma_n = n u / (1 - n u),
    u = 2^-24, whatever the summation order (FMA included); ReLU is exact. The rounding delta_k
    made at affine node k reaches the rows a_y through the rest of the network, whose Jacobian
    is enclosed by interval arithmetic over the box (ReLU masks 1 / 0 / [0, 1] for active /
    inactive / unstable neurons); by the mean-value theorem along the perturbed path the row error
    is at most sum_k sup|J_k| delta_k. Neurons are classed stable only if their bounds clear 0 by
    a relative 1e-3 (far above the accumulated float32 error, measured ~1e-6 relative), so
    paths that flip a neuron are covered by the [0, 1] mask. First order: O(u^2) terms are
    dropped; the caller multiplies by ``VerifyOptions.float_safety`` (default 4).
    The input rounding fl32(x) is included (delta_0 = u |x|).
    """
    lo, hi = bounds.lo, bounds.hi
    batch = lo.shape[0]
    mag: list = [np.maximum(np.abs(lo), np.abs(hi))]
    delta: dict[int, np.ndarray] = {0: _F32_U * mag[0]}
    for k, node in enumerate(net.nodes[1:], start=1):
        if isinstance(node, Relu):
            mag.append(np.maximum(bounds.pre[k][1], 0.0))
            continue
        fan_in = sum(w.shape[1] for w in node.weights) + 1
        gamma = fan_in * _F32_U / (1.0 - fan_in * _F32_U)
        dot = np.abs(node.bias)[None, :]
        for p, w in zip(node.parents, node.weights):
            dot = dot + mag[p] @ np.abs(w).T
        delta[k] = 1.01 * gamma * dot          # 1.01: |h| of float path vs exact path
        mag.append(dot)
    # backward interval Jacobian of the rows a_y w.r.t. every node's output
    m = a_y.shape[0]
    jl: dict[int, np.ndarray] = {net.output_node: np.broadcast_to(a_y, (batch, m, a_y.shape[1]))}
    jh: dict[int, np.ndarray] = {net.output_node: jl[net.output_node]}
    total = np.zeros((batch, m))
    for k in range(net.output_node, -1, -1):
        if k not in jl:
            continue
        lo_k, hi_k = jl.pop(k), jh.pop(k)
        if k in delta:
            total = total + np.einsum("bmj,bj->bm", np.maximum(np.abs(lo_k), np.abs(hi_k)),
                                      delta[k])
        if k == 0:
            break
        node = net.nodes[k]
        if isinstance(node, Relu):
            l, u = bounds.pre[k]
            slack = 1e-3 * (np.abs(l) + np.abs(u)) + 1e-9
            act = (l > slack)[:, None, :]
            dead = (u < -slack)[:, None, :]
            nl = np.where(act, lo_k, np.where(dead, 0.0, np.minimum(lo_k, 0.0)))
            nh = np.where(act, hi_k, np.where(dead, 0.0, np.maximum(hi_k, 0.0)))
            parts = [(node.parent, nl, nh)]
        else:
            mid, rad = 0.5 * (lo_k + hi_k), 0.5 * (hi_k - lo_k)
            parts = [(p, matmul_rows(mid, w) - matmul_rows(rad, np.abs(w)),
                      matmul_rows(mid, w) + matmul_rows(rad, np.abs(w)))
                     for p, w in zip(node.parents, node.weights)]
        for p, nl, nh in parts:
            if p in jl:
                jl[p], jh[p] = jl[p] + nl, jh[p] + nh
            else:
                jl[p], jh[p] = nl, nh
    return total
