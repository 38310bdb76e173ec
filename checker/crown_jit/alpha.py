"""alpha-CROWN on the output pass (Xu et al. 2021).

The per-box pass (:func:`checker.crown_jit.box._one_box`) bounds each output row with CROWN's lower
slopes at the unstable ReLUs (adaptive, and all-zero; the better of the two). Here, with every
pre-activation bound of the box fixed, the lower slope of each unstable neuron becomes a free
parameter alpha in [0, 1], one per (row, neuron), and a few projected Adam steps move them up the
exact (sub)gradient of the row's lower bound; the best bound met is kept, with its line.

Why it is sound: for a neuron with l < 0 < u and any alpha in [0, 1], alpha z <= relu(z) for
every z in [l, u] (z >= 0: alpha z <= z; z < 0: alpha z <= 0), so each alpha vector is a
valid lower relaxation and the backward pass through it gives a valid linear lower bound
``a x + c <= row(x)`` on the box, exactly as CROWN's own slopes do (which are two such alpha
vectors: the start of the search). The search only decides *which* valid bound is returned;
its float64 rounding is the same kind the caller's float32 margin already covers.

Gradient (reverse mode through the backward pass, a forward sweep over the layers): with
``A_j`` the rows' coefficients on the outputs of ReLU layer j and ``P_j`` those on its
inputs, the bound is ``const + sum_t a0_t c_t - |a0_t| r_t``; ``dB/da0 = c - sign(a0) r``,
``dB/dP_j = b_j + W_j dB/dA_{j-1}`` (dB/dA_{-1} = dB/da0), ``dB/dA_j = dB/dP_j * slope +
[A_j < 0] t_j`` (t: upper intercept) and ``dB/dalpha_j = dB/dP_j * A_j`` where ``A_j >= 0``
at an unstable neuron (0 elsewhere).

Glossary: alive[j] = neurons of ReLU j with u > 0 (positions s index them); gathered[j] =
affine j restricted to alive[j] rows and alive[j - 1] columns (all inputs for j = 0).
"""
from __future__ import annotations

import numpy as np

from checker.crown_jit.jit import List, ivec, mat as _mat, njit, vec

__all__ = ["ALPHA_LR", "_alpha_output_pass", "_alpha_rows", "_layer_lists"]

# Adam step on the lower slopes (in [0, 1]) of alpha_steps; on 32 AllInOne cells 10 steps at
# 0.3 came within 0.004 deg mean width of 20 at 0.1 (BENCHMARKS.md "control bounds")
ALPHA_LR = 0.3
_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-12


@njit
def _add_bias(const, nxt, b, idx):
    """const += nxt @ b[idx]: the bias of the live neurons a backward pass goes through."""
    for q in range(nxt.shape[0]):
        acc = 0.0
        for s in range(idx.size):
            acc += nxt[q, s] * b[idx[s]]
        const[q] += acc


@njit
def _conc_min(a, const, c, r):
    """min over the box of a x + const."""
    out = const.copy()
    for q in range(a.shape[0]):
        acc = 0.0
        for t in range(c.size):
            acc += a[q, t] * c[t] - abs(a[q, t]) * r[t]
        out[q] += acc
    return out


@njit
def _alpha_back(a, const, top, gathered, biases, alive, slopes, rup, rt, coef):
    """Backward pass of rows ``a`` (on ReLU ``top``'s live outputs) with per-row lower slopes
    ``slopes[j]`` (m, |alive_j|); records each layer's coefficients in ``coef[j]``."""
    rows = a.shape[0]
    j = top
    while True:
        idx = alive[j]
        up_s, up_t, al = rup[j], rt[j], slopes[j]
        cols = idx.size
        coef[j] = a.copy()
        nxt = np.empty((rows, cols))
        for q in range(rows):
            for s in range(cols):
                v = a[q, s]
                if v >= 0.0:
                    nxt[q, s] = v * al[q, s]
                else:
                    nxt[q, s] = v * up_s[idx[s]]
                    const[q] += v * up_t[idx[s]]
        b = biases[j]
        _add_bias(const, nxt, b, idx)
        a = nxt @ gathered[j]
        if j == 0:
            break
        j -= 1
    return a, const


@njit
def _alpha_grads(a0, top, gathered, biases, alive, slopes, rup, rt, coef, unstable, c, r, out):
    """d bound / d slopes[j] into ``out[j]`` (0 where the slope is not free); see module."""
    rows, n_in = a0.shape
    g = np.empty((rows, n_in))
    for q in range(rows):
        for t in range(n_in):
            sg = 1.0 if a0[q, t] > 0.0 else (-1.0 if a0[q, t] < 0.0 else 0.0)
            g[q, t] = c[t] - sg * r[t]
    for j in range(top + 1):
        idx = alive[j]
        gp = g @ gathered[j].T                      # (rows, |alive_j|): dB/dP_j less bias
        b, up_s, up_t, al, A, un = biases[j], rup[j], rt[j], slopes[j], coef[j], unstable[j]
        gn = np.empty((rows, idx.size))
        o = out[j]
        for q in range(rows):
            for s in range(idx.size):
                d = gp[q, s] + b[idx[s]]
                v = A[q, s]
                if v >= 0.0:
                    o[q, s] = d * v if un[s] else 0.0
                    gn[q, s] = d * al[q, s]
                else:
                    o[q, s] = 0.0
                    gn[q, s] = d * up_s[idx[s]] + up_t[idx[s]]
        g = gn


@njit
def _alpha_output_pass(a_top, const_top, top, gathered, biases, alive, pre_l, rlo, rlo0,
                      use_zero, rup, rt, c, r, a_x, steps, lr, lower, a0_best, const_best):
    """Raise ``lower`` (m,) by ``steps`` Adam steps on the rows' lower slopes (module).

    Starts, per row q, from CROWN's adaptive slopes ``rlo`` or the zero slopes ``rlo0``
    (``use_zero[q]``: the one that gave ``lower[q]``); wherever a step's bound beats
    ``lower[q]``, ``lower[q]``, ``a0_best[q]`` (input coefficients, ``a_x`` included) and
    ``const_best[q]`` are replaced by it. Returns the number of rows improved."""
    rows = a_top.shape[0]
    for j in range(top + 1):
        if alive[j].size == 0:
            return 0                   # nothing passes below a dead layer: nothing to tune
    slopes, mom, vel, grad, coef = (List.empty_list(_mat), List.empty_list(_mat),
                                    List.empty_list(_mat), List.empty_list(_mat),
                                    List.empty_list(_mat))
    unstable = List()
    for j in range(top + 1):
        idx = alive[j]
        s_j = np.empty((rows, idx.size))
        un = np.empty(idx.size, dtype=np.bool_)
        for s in range(idx.size):
            un[s] = pre_l[j][idx[s]] < 0.0
            for q in range(rows):
                s_j[q, s] = rlo0[j][idx[s]] if use_zero[q] else rlo[j][idx[s]]
        slopes.append(s_j)
        unstable.append(un)
        mom.append(np.zeros((rows, idx.size)))
        vel.append(np.zeros((rows, idx.size)))
        grad.append(np.zeros((rows, idx.size)))
        coef.append(np.zeros((rows, idx.size)))
    improved = np.zeros(rows, dtype=np.bool_)
    for t in range(steps + 1):
        a0, const = _alpha_back(a_top.copy(), const_top.copy(), top, gathered, biases, alive,
                                 slopes, rup, rt, coef)
        a0 = a0 + a_x
        low = _conc_min(a0, const, c, r)
        for q in range(rows):
            if low[q] > lower[q]:
                lower[q] = low[q]
                a0_best[q, :] = a0[q, :]
                const_best[q] = const[q]
                improved[q] = True
        if t == steps:
            break
        _alpha_grads(a0, top, gathered, biases, alive, slopes, rup, rt, coef, unstable, c, r, grad)
        k = t + 1
        c1, c2 = 1.0 - _BETA1 ** k, 1.0 - _BETA2 ** k
        for j in range(top + 1):
            g, mo, ve, sl, un = grad[j], mom[j], vel[j], slopes[j], unstable[j]
            for q in range(rows):
                for s in range(sl.shape[1]):
                    if not un[s]:
                        continue
                    mo[q, s] = _BETA1 * mo[q, s] + (1.0 - _BETA1) * g[q, s]
                    ve[q, s] = _BETA2 * ve[q, s] + (1.0 - _BETA2) * g[q, s] * g[q, s]
                    step = lr * (mo[q, s] / c1) / (np.sqrt(ve[q, s] / c2) + _EPS)
                    sl[q, s] = min(1.0, max(0.0, sl[q, s] + step))
    return int(np.sum(improved))


@njit
def _layer_lists(ws, dims):
    """The per-layer arrays of the box as typed lists (what the alpha-CROWN part reads; the
    slopes of dead neurons are left unset, and that part reads live neurons only)."""
    pre_l, _, rlo, rlo0, rup, rt, alive, n_alive, gbuf, goff = ws[:10]
    n_in = dims[0]
    pl, lo_s, lo0_s, up_s, up_t = (List.empty_list(vec), List.empty_list(vec),
                                   List.empty_list(vec), List.empty_list(vec),
                                   List.empty_list(vec))
    live, gathered = List.empty_list(ivec), List.empty_list(_mat)
    for k in range(dims.size - 2):
        n_k = dims[k + 1]
        pl.append(pre_l[k, :n_k].copy())
        lo_s.append(rlo[k, :n_k].copy())
        lo0_s.append(rlo0[k, :n_k].copy())
        up_s.append(rup[k, :n_k].copy())
        up_t.append(rt[k, :n_k].copy())
        live.append(alive[k, :n_alive[k]].copy())
        width = n_in if k == 0 else n_alive[k - 1]
        g = goff[k]
        gathered.append(gbuf[g:g + n_alive[k] * width].reshape((n_alive[k], width)).copy())
    return pl, lo_s, lo0_s, up_s, up_t, live, gathered


@njit
def _alpha_rows(ws, dims, biases, a_x, m, alpha_steps, alpha_lr, low_out):
    """The output rows of the box in ``ws`` (:func:`checker.crown_jit.workspace._workspace`,
    after :func:`checker.crown_jit.backward._output_rows`) raised by ``alpha_steps``
    alpha-CROWN steps: ``low_out`` (m,), the rows' input coefficients ``a0`` and constants
    ``cst`` are replaced wherever a step's bound is better."""
    (pre_l, pre_u, rlo, rlo0, rup, rt, alive, n_alive, gbuf, goff, src, buf_a, buf_b, nxt,
     cst, cst_z, cst_top, bnd, cv, rv, ctr, rad, pc, pr, unstable, a0, use_zero, blas, row_sum,
     col_major) = ws
    n_in = dims[0]
    top = dims.size - 3
    cols = n_alive[top]
    pl, lo_s, lo0_s, up_s, up_t, live, gathered = _layer_lists(ws, dims)
    a_top = np.empty((m, cols))
    for q in range(m):
        for s in range(cols):
            a_top[q, s] = src[q * cols + s]
    _alpha_output_pass(a_top, cst_top[:m].copy(), top, gathered, biases, live, pl, lo_s,
                      lo0_s, use_zero[:m].copy(), up_s, up_t, cv, rv, a_x, alpha_steps,
                      alpha_lr, low_out, a0[:m * n_in].reshape((m, n_in)), cst[:m])
