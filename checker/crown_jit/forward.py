"""The layer sweep of a box: per ReLU layer, IBP from the live inputs, the known bounds
intersected, CROWN rows back to the input for each neuron IBP leaves unstable
(:func:`checker.crown_jit.backward._back`, for a layer that does not read the input), the
bounds stored to float32 rounded outward, and the CROWN relaxation of the live neurons with
the layer's affine gathered on them.

Sound because each bound is valid (IBP, the known bounds on a containing box, CROWN's linear
relaxation) and their intersection is too; the float32 store moves every bound outward first
(:data:`_OUT_REL`), which round-to-nearest cannot undo.
"""
from __future__ import annotations

import numpy as np

from checker.crown_jit.backward import _back
from checker.crown_jit.jit import njit

__all__ = ["_OUT_REL", "_forward"]

# widening before the float32 store of known bounds: round-to-nearest moves a normal number by
# at most 2^-24 of itself, so first moving it outward by 2^-22 of itself keeps it outward
_OUT_REL = 2.0 ** -22


@njit
def _forward(w3, wt3, b2, dims, lo, hi, known_l, known_u, pre_out_l, pre_out_u, crown_rows, ws,
             layers):
    """The pre-activation bounds, relaxations and gathered affines of box [lo, hi] into
    ``ws`` (:func:`checker.crown_jit.workspace._workspace`: ``pre_l`` / ``pre_u``, ``rlo`` /
    ``rlo0`` / ``rup`` / ``rt``, ``alive`` / ``n_alive``, ``gbuf``, and the box's centre and
    radius ``cv`` / ``rv``), and the bounds rounded outward to float32 into ``pre_out_l`` /
    ``pre_out_u``. ``known_l`` / ``known_u``, ``crown_rows``: see
    :func:`checker.crown_jit.box._one_box`; ``layers``: the buffers ``_back`` reads."""
    (pre_l, pre_u, rlo, rlo0, rup, rt, alive, n_alive, gbuf, goff, src, buf_a, buf_b, nxt,
     cst, cst_z, cst_top, bnd, cv, rv, ctr, rad, pc, pr, unstable, a0, use_zero, blas, row_sum,
     col_major) = ws
    n_aff = dims.size - 1
    n_in = lo.size
    for t in range(n_in):
        cv[t] = 0.5 * (lo[t] + hi[t])
        rv[t] = 0.5 * (hi[t] - lo[t])
    off = 0
    for k in range(n_aff - 1):
        n_k = dims[k + 1]
        # IBP of affine k from the live inputs only (every input for k = 0)
        for i in range(n_k):
            ctr[i] = b2[k, i]
            rad[i] = 0.0
        n_src = n_in if k == 0 else n_alive[k - 1]
        for s in range(n_src):
            if k == 0:
                col, va, vb = s, cv[s], rv[s]
            else:
                col, va, vb = alive[k - 1, s], pc[s], pr[s]
            for i in range(n_k):
                wv = wt3[k, col, i]
                ctr[i] += wv * va
                rad[i] += abs(wv) * vb
        kl, ku = known_l[off:off + n_k], known_u[off:off + n_k]
        for i in range(n_k):
            pre_l[k, i] = max(ctr[i] - rad[i], kl[i])
            pre_u[k, i] = min(ctr[i] + rad[i], ku[i])
        if k > 0 and crown_rows:
            m = 0
            for i in range(n_k):
                if pre_l[k, i] < 0.0 and pre_u[k, i] > 0.0:
                    unstable[m] = i
                    m += 1
            if m:
                cols = n_alive[k - 1]
                for q in range(m):
                    i = unstable[q]
                    for s in range(cols):
                        wv = w3[k, i, alive[k - 1, s]]
                        src[q * cols + s] = wv
                        src[(m + q) * cols + s] = -wv
                    cst[q] = b2[k, i]
                    cst[m + q] = -b2[k, i]
                res = _back(src, buf_a, buf_b, nxt, 2 * m, k - 1, cst, rlo, layers, b2, n_in)
                for q in range(2 * m):
                    acc = 0.0
                    for t in range(n_in):
                        v = res[q * n_in + t]
                        acc += v * cv[t] - abs(v) * rv[t]
                    bnd[q] = cst[q] + acc
                for q in range(m):
                    i = unstable[q]
                    pre_l[k, i] = max(pre_l[k, i], bnd[q])
                    pre_u[k, i] = min(pre_u[k, i], -bnd[m + q])
        # this layer's slices of the flat output bounds, like kl / ku above (plain range
        # indices: no negative-index wrap in the loops below)
        po_l, po_u = pre_out_l[off:off + n_k], pre_out_u[off:off + n_k]
        for i in range(n_k):
            li = pre_l[k, i]
            ui = max(pre_u[k, i], li)
            pre_u[k, i] = ui
            # to float32 rounded outward (see _OUT_REL), and never outside the
            # known float32 bounds (valid too): no drift with depth
            po_l[i] = max(np.float32(li - abs(li) * _OUT_REL), kl[i])
            po_u[i] = min(np.float32(ui + abs(ui) * _OUT_REL), ku[i])
        # CROWN relaxation of the live neurons (u > 0, or l >= 0: l = u = 0 included):
        # lower slope, upper slope, upper intercept; a dead neuron's are never read
        n_live = 0
        for i in range(n_k):
            li, ui = pre_l[k, i], pre_u[k, i]
            if li >= 0.0:
                rlo[k, i], rlo0[k, i], rup[k, i], rt[k, i] = 1.0, 1.0, 1.0, 0.0
            elif ui > 0.0:
                d = ui - li
                us = ui / d
                if not us > 0.0:        # underflow: passes nothing on
                    continue
                rup[k, i], rt[k, i] = us, -li * ui / d
                rlo[k, i], rlo0[k, i] = (1.0 if ui >= -li else 0.0), 0.0
            else:
                continue
            alive[k, n_live] = i
            lo_i = max(li, 0.0)
            pc[n_live] = 0.5 * (lo_i + ui)
            pr[n_live] = 0.5 * (ui - lo_i)
            n_live += 1
        n_alive[k] = n_live
        # affine k on the live rows and the live (all, for k = 0) columns
        g = goff[k]
        width = n_in if k == 0 else n_alive[k - 1]
        for s in range(n_live):
            row = alive[k, s]
            for t in range(width):
                gbuf[g + s * width + t] = w3[k, row, t if k == 0 else alive[k - 1, t]]
        off += n_k
