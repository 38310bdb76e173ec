"""CROWN's backward pass: rows of coefficients on a layer's live outputs carried down to the
input through each ReLU's relaxation (lower slope where the coefficient is >= 0, the chord
where it is < 0) and each gathered affine; and the output rows of a box, bounded with both
lower slopes.

Every step is a valid linear relaxation in float64 on the exact float64 values of the
float32 weights (the package's docstring); the products call BLAS directly
(:func:`checker.crown_jit.blas._gemm`), giving np.dot's numbers.
"""
from __future__ import annotations

import numpy as np

from checker.crown_jit.blas import _gemm
from checker.crown_jit.jit import njit

__all__ = ["_back", "_line_min", "_output_rows"]


@njit
def _back(src, buf_a, buf_b, nxt, rows, j, const, slopes, ws_layers, b2, n_in):
    """Lower bounds of ``rows`` rows (flat in ``src``, on the live outputs of ReLU j) +
    ``const`` (updated in place), down to the input: returns the buffer holding the (rows,
    n_in) coefficients (``buf_a`` or ``buf_b``; ``src`` is only read). ``slopes``: the
    lower slopes to use (``rlo`` or ``rlo0``)."""
    alive, n_alive, rup, rt, gbuf, goff, blas, bias, col_major = ws_layers
    dst, flip = buf_a, False
    while True:
        cols = n_alive[j]
        # the relaxation and the bias of the live neurons passed through, on a column-major
        # copy, so that the loops run over the rows contiguously (and vectorize): each row's
        # sums still add their terms in the order of s, so the numbers are those of the loops
        # row by row (a row's upper-intercept sum gains exact zeros where v >= 0, which can
        # only turn a -0.0 into +0.0)
        for q in range(rows):
            for s in range(cols):
                col_major[s * rows + q] = src[q * cols + s]
        for q in range(rows):
            bias[q] = 0.0
        for s in range(cols):
            col = alive[j, s]
            lo_s, up_s, up_t, b = slopes[j, col], rup[j, col], rt[j, col], b2[j, col]
            base = s * rows
            for q in range(rows):
                v = col_major[base + q]
                neg = v < 0.0
                w = v * (up_s if neg else lo_s)
                col_major[base + q] = w
                const[q] += v * up_t if neg else 0.0
                bias[q] += w * b
        for q in range(rows):
            for s in range(cols):
                nxt[q * cols + s] = col_major[s * rows + q]
        for q in range(rows):
            const[q] += bias[q]
        width = n_in if j == 0 else n_alive[j - 1]
        if cols == 0:                   # every neuron of ReLU j dead: nothing passes
            for e in range(rows * width):
                dst[e] = 0.0
        elif rows > 1 and width > 1:
            _gemm(nxt.ctypes.data, gbuf.ctypes.data + 8 * goff[j], dst.ctypes.data, rows,
                  cols, width, blas)
        else:                           # np.dot's vector cases (gemv / dot)
            g = goff[j]
            np.dot(nxt[:rows * cols].reshape((rows, cols)),
                   gbuf[g:g + cols * width].reshape((cols, width)),
                   dst[:rows * width].reshape((rows, width)))
        if j == 0:
            return dst
        src = dst
        flip = not flip
        dst = buf_b if flip else buf_a
        j -= 1


@njit
def _line_min(coef, const, add, rows, cv, rv, n_in, out):
    """out[q] = min over the box of (coef[q] + add[q]) x + const[q] (``add``: rows of a_x)."""
    for q in range(rows):
        acc = 0.0
        for t in range(n_in):
            v = coef[q * n_in + t] + add[q, t]
            acc += v * cv[t] - abs(v) * rv[t]
        out[q] = const[q] + acc


@njit
def _output_rows(a_y, a_x, wy, cy, dims, b2, two_slopes, ws, layers, low_out):
    """Lower bounds ``low_out`` (m,) of the rows a_x x + a_y N(x) over the box in ``ws``
    (:func:`checker.crown_jit.workspace._workspace`, after the layer sweep of
    :func:`checker.crown_jit.forward._forward`): one backward pass from the output with
    CROWN's adaptive lower slopes and, with ``two_slopes``, one with lower slope 0 at every
    unstable ReLU; each row keeps the better bound, its input coefficients (``a_x``
    included) in ``a0``, its constant in ``cst`` and which one it was in ``use_zero``.
    ``wy`` / ``cy``: a_y times the last affine's weights / bias; ``layers``: the buffers
    :func:`_back` reads."""
    (pre_l, pre_u, rlo, rlo0, rup, rt, alive, n_alive, gbuf, goff, src, buf_a, buf_b, nxt,
     cst, cst_z, cst_top, bnd, cv, rv, ctr, rad, pc, pr, unstable, a0, use_zero, blas, row_sum,
     col_major) = ws
    n_aff = dims.size - 1
    n_in = dims[0]
    top = n_aff - 2
    m = a_y.shape[0]
    cols = n_alive[top]
    for q in range(m):
        for s in range(cols):
            src[q * cols + s] = wy[q, alive[top, s]]
        cst[q] = cy[q]
        cst_z[q] = cy[q]
        cst_top[q] = cy[q]
    res = _back(src, buf_a, buf_b, nxt, m, top, cst, rlo, layers, b2, n_in)
    for e in range(m * n_in):
        a0[e] = res[e]
    _line_min(a0, cst, a_x, m, cv, rv, n_in, low_out)
    for q in range(m):
        use_zero[q] = False
    if two_slopes:
        # on AllInOne.onnx BaB leaves the zero slopes alone give a 24 % smaller median gap
        # than CROWN's adaptive ones, the better of both 27 %; each is a valid lower bound
        res = _back(src, buf_a, buf_b, nxt, m, top, cst_z, rlo0, layers, b2, n_in)
        _line_min(res, cst_z, a_x, m, cv, rv, n_in, bnd)
        for q in range(m):
            if bnd[q] > low_out[q]:
                low_out[q] = bnd[q]
                for t in range(n_in):
                    a0[q * n_in + t] = res[q * n_in + t]
                cst[q] = cst_z[q]
                use_zero[q] = True
    for q in range(m):
        for t in range(n_in):
            a0[q * n_in + t] = a0[q * n_in + t] + a_x[q, t]
