"""The buffers of one call, allocated once and reused by every box (:func:`_workspace` for the
per-box pass, :func:`_f32_workspace` for the float32 error).

Why buffers: a box's arithmetic is small (a few dozen live neurons per layer), so what a box costs
is mostly per-operation overhead; with per-layer arrays and typed lists each box made ~200
allocations and as many reference-count updates. Here every per-layer quantity is a row of a 2-D
buffer (``pre_l[k, i]``, ``alive[k, s]``), each gathered matrix a slice of one flat buffer, and the
backward passes alternate between two preallocated buffers, their products by the BLAS call that ``a
@ b`` makes into a fresh array (:func:`checker.crown_jit.blas._gemm`); every loop keeps the
arithmetic and its order, so the numbers are those of per-layer arrays.

Glossary (per box): n_k = dims[k + 1] neurons in ReLU layer k; ``alive[k, :n_alive[k]]`` its
neurons with upper slope > 0 (positions s index them); gathered k = affine k restricted to
those rows and to the live neurons of ReLU k - 1 (all inputs for k = 0), stored row-major at
``gbuf[goff[k]:]``; ``rlo`` / ``rlo0`` / ``rup`` / ``rt``: CROWN's adaptive lower slope, the
zero lower slope, the upper slope and the upper intercept of each neuron.

The per-box buffers, in the order of :func:`_workspace`'s tuple (every kernel of the pass
unpacks it under these names): pre_l, pre_u, rlo, rlo0, rup, rt (n_relu_layers, width);
alive (same, intp), n_alive; gbuf, goff (the gathered matrices); src, buf_a, buf_b, nxt (rows
of a backward pass); cst, cst_z, cst_top, bnd (their constants and bounds); cv, rv (the box's
centre and radius); ctr, rad, pc, pr (a layer's IBP and its live outputs' centre and radius);
unstable; a0 (the output rows' input coefficients); use_zero; blas (see ``_gemm``); row_sum,
col_major (the relaxation's scratch).
"""
from __future__ import annotations

import numpy as np

from checker.crown_jit.jit import njit

__all__ = ["_workspace", "_f32_workspace"]


@njit
def _workspace(dims, m_out, dgemm):
    """The buffers of :func:`_one_box` for a chain with layer sizes ``dims`` (n_in first)
    and ``m_out`` output rows (see the module); ``dgemm``: the BLAS dgemm's address
    (:func:`checker.crown_jit.blas._gemm`)."""
    n_in = dims[0]
    n_relu_layers = dims.size - 2
    width = max(dims.max(), 1)
    goff = np.zeros(n_relu_layers + 1, dtype=np.intp)
    for k in range(n_relu_layers):
        goff[k + 1] = goff[k] + dims[k + 1] * (n_in if k == 0 else dims[k])
    rows = max(2 * width, m_out)
    layer = (n_relu_layers, width)
    return (np.empty(layer), np.empty(layer), np.empty(layer), np.empty(layer),
            np.empty(layer), np.empty(layer), np.empty(layer, dtype=np.intp),
            np.zeros(n_relu_layers, dtype=np.intp), np.empty(max(goff[-1], 1)), goff,
            np.empty(rows * width), np.empty(rows * width), np.empty(rows * width),
            np.empty(rows * width), np.empty(rows), np.empty(rows), np.empty(rows),
            np.empty(rows), np.empty(n_in), np.empty(n_in), np.empty(width), np.empty(width),
            np.empty(width), np.empty(width), np.empty(width, dtype=np.intp),
            np.empty(m_out * n_in), np.empty(m_out, dtype=np.bool_),
            (dgemm, np.zeros(6, dtype=np.int32), np.array([1.0, 0.0]),
             np.array([ord("n")], dtype=np.uint8)), np.empty(rows), np.empty(rows * width))


@njit
def _f32_workspace(dims, m):
    """The buffers of :func:`checker.crown_jit.float32_error._float32_error` for layer sizes
    ``dims`` and ``m`` rows."""
    n_aff = dims.size - 1
    width = max(dims.max(), 1)
    d_off = np.zeros(n_aff + 2, dtype=np.intp)       # deltas of layer k at d_off[k + 1]
    d_off[1] = dims[0]
    for k in range(n_aff):
        d_off[k + 2] = d_off[k + 1] + dims[k + 1]
    t_off = np.zeros(n_aff, dtype=np.intp)           # thresholds of ReLU k at t_off[k]
    for k in range(n_aff - 1):
        t_off[k + 1] = t_off[k] + dims[k + 1]
    return (d_off, t_off, np.empty(d_off[n_aff + 1]), np.empty(max(t_off[n_aff - 1], 1)),
            np.empty(width), np.empty(width), np.empty(width), np.empty(width),
            np.empty((m, width)), np.empty((m, width)), np.empty((m, width)),
            np.empty((m, width)), np.empty(width, dtype=np.intp), np.empty(m))
