"""CROWN bounds and the float32 margin for chain networks, compiled per box (numba).

Why this exists: on the branch-and-bound boxes of the TaxiNet networks only a few dozen of the
256 neurons per layer are alive and a handful unstable, so a box's real work is ~10^5
multiply-adds; the numpy engine (:mod:`checker.bounds`, :mod:`checker.crown_chain`) spends
~1 ms per box in array overhead (padding boxes into groups, gathers, dense IBP). This module does
the *same* computation box by box in compiled loops restricted to the live neurons: measured on
AllInOne.onnx cell boxes, 0.25 against 0.65 ms per box at latent width 0.025 and 2.3 against
7 ms on the whole latent box (the whole-process ratio is in ``make bench``, section
``baseline``). Each layer is a few passes over its neurons (IBP from the live inputs, the known
bounds, the outward float32 store, the relaxation of the live neurons) in buffers allocated
once per call, every loop over a weight matrix reads it once (|W| taken on the fly), and the
backward passes' products call BLAS directly (the section "the per-box pass" below; BENCHMARKS.md,
"control bounds: the kernel" and "the per-box pass in buffers").

What is computed, per box (identical to ``crown_pre(net, lo, hi)`` followed by
``linear_lower`` and :func:`checker.float_margin.float32_error`, up to float64 summation order,
tested to 1e-9 relative in ``tests/checker/test_crown_jit.py``):

* pre-activation bounds of every ReLU layer: IBP (centre/radius), then for a layer that does not
  read the input, CROWN rows (+e_i and -e_i) for each neuron IBP leaves unstable, back through
  every lower layer with the CROWN relaxation of that layer (chord above; lower slope 1 if
  u >= -l else 0), intersected with IBP;
* lower bounds of the rows ``a_x x + a_y N(x) + c_row`` by one more backward pass from the output;
* optionally (``alpha_steps``) alpha-CROWN on that output pass: the lower slopes of the
  unstable ReLUs as free parameters in [0, 1], raised by projected Adam steps with every
  pre-activation bound fixed (the section "alpha-CROWN" below holds its soundness argument);
* the forward-error bound of float32 inference for the rows ``a_y`` (Higham Thm 3.5 with the
  live-term count, interval Jacobian back from the output): the same formula and thresholds as
  :func:`checker.float_margin.float32_error`, whose docstring holds the soundness argument.

Soundness is the numpy engine's: every step is a valid linear relaxation in float64 on the
exact float64 values of the float32 weights; the float64 rounding of these loops (relative ~1e-16
of the magnitudes involved) is covered by the float32 margin, which the caller multiplies by
``VerifyOptions.float_safety`` (4). Dead neurons (u <= 0) have zero slopes and pass nothing back,
so restricting every product to live neurons drops only exact zeros (their slopes are not
even stored).

Chain networks only (node k reads node k-1, Affine and Relu alternating, the last node Affine);
:func:`available` says whether a network can take this path.
"""
from __future__ import annotations

import functools

import numpy as np

from checker.crown_chain import is_chain
from checker.io.onnx_graph import Affine, Network

try:
    import numba as _nb
    from numba import types as _types
    from numba.typed import List
except ImportError:                      # available() is then False and nothing below is called
    _nb = None

if _nb is not None:
    from llvmlite import ir as _ir
    from numba.core import cgutils as _cgutils
    from numba.extending import get_cython_function_address, intrinsic

    @intrinsic
    def _call_at(typingctx, address, args):
        """Call the C function at ``address`` (uint64) with ``args`` (13 uint64: the pointer
        arguments of a Fortran dgemm). An address passed in, not a ctypes global, so that
        numba can cache the functions that call it."""
        sig = _types.void(address, args)

        def codegen(context, builder, signature, llargs):
            fnty = _ir.FunctionType(_ir.VoidType(), [_ir.IntType(64)] * 13)
            fn = builder.inttoptr(llargs[0], fnty.as_pointer())
            builder.call(fn, _cgutils.unpack_tuple(builder, llargs[1], 13))
            return context.get_dummy_value()
        return sig, codegen

__all__ = ["available", "ChainKernel", "bound_rows", "bound_rows_known"]

_F32_U = 2.0 ** -24
# widening before the float32 store of known bounds: round-to-nearest moves a normal number by
# at most 2^-24 of itself, so first moving it outward by 2^-22 of itself keeps it outward
_OUT_REL = 2.0 ** -22
# Adam step on the lower slopes (in [0, 1]) of alpha_steps; on 32 AllInOne cells 10 steps at
# 0.3 came within 0.004 deg mean width of 20 at 0.1 (BENCHMARKS.md "control bounds")
ALPHA_LR = 0.3


def available(net: Network) -> bool:
    """Can ``net`` use this path (numba importable, a plain Affine/Relu chain ending in Affine)?"""
    if _nb is None:
        return False
    return is_chain(net) and isinstance(net.nodes[-1], Affine)


class ChainKernel:
    """The chain's weights as numba typed lists and as zero-padded stacks (built once per
    network): ``padded`` = (W (n_aff, out, in), W transposed, biases (n_aff, out), layer
    sizes (n_in first)), which the per-box pass indexes without a list lookup."""

    def __init__(self, net: Network) -> None:
        if not available(net):
            raise ValueError("ChainKernel needs numba and an Affine/Relu chain network")
        affines = [n for n in net.nodes[1:] if isinstance(n, Affine)]
        self.weights = List([np.ascontiguousarray(a.weights[0], dtype=np.float64)
                             for a in affines])
        self.biases = List([np.ascontiguousarray(a.bias, dtype=np.float64) for a in affines])
        self.n_inputs = net.n_inputs
        self.n_outputs = int(affines[-1].bias.shape[0])
        # pre-activation bounds of all ReLU layers side by side (the layout of bound_rows_known)
        self.n_relu = int(sum(a.bias.shape[0] for a in affines[:-1]))
        dims = np.array([self.n_inputs] + [b.size for b in self.biases], dtype=np.intp)
        w3 = np.zeros((len(affines), dims[1:].max(), dims[:-1].max()))
        b2 = np.zeros((len(affines), dims[1:].max()))
        for k, (w, b) in enumerate(zip(self.weights, self.biases)):
            w3[k, :w.shape[0], :w.shape[1]] = w
            b2[k, :b.size] = b
        self.padded = (w3, np.ascontiguousarray(w3.transpose(0, 2, 1)), b2, dims)


@functools.lru_cache(maxsize=1)
def _dgemm_address() -> np.uint64:
    """Where scipy's BLAS dgemm (the one numba's np.dot calls, see :func:`_gemm`) is in this
    process: looked up here, per process, never stored with a kernel that could travel."""
    return np.uint64(get_cython_function_address("scipy.linalg.cython_blas", "dgemm"))


def bound_rows(kernel: ChainKernel, lo: np.ndarray, hi: np.ndarray, a_y: np.ndarray,
               a_x: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(lower bounds (B, m) of a_x x + a_y N(x) over each box, float32 error (B, m) of a_y N).

    The error is the unscaled bound of |a_y (float32 inference - exact N)|; sound use is
    ``lower - float_safety * error``.
    """
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    a_y = np.ascontiguousarray(np.atleast_2d(a_y), dtype=np.float64)
    if a_x is None:
        a_x = np.zeros((a_y.shape[0], kernel.n_inputs))
    a_x = np.ascontiguousarray(a_x, dtype=np.float64)
    if lo.shape != hi.shape or lo.ndim != 2 or lo.shape[1] != kernel.n_inputs:
        raise ValueError(f"boxes must be (B, {kernel.n_inputs}), got {lo.shape} / {hi.shape}")
    if a_y.shape[1] != kernel.n_outputs or a_x.shape != (a_y.shape[0], kernel.n_inputs):
        raise ValueError("a_y must be (m, n_outputs) and a_x (m, n_inputs)")
    n = lo.shape[0]
    lower, err, _, _, _ = _bound_boxes(
        *kernel.padded, _dgemm_address(), kernel.weights, kernel.biases, lo, hi, a_y, a_x,
        np.full((n, kernel.n_relu), -np.inf, np.float32),
        np.full((n, kernel.n_relu), np.inf, np.float32), np.arange(n),
        np.empty((n, kernel.n_relu), np.float32), np.empty((n, kernel.n_relu), np.float32),
        np.arange(n), np.ones(n, dtype=np.bool_), False, np.zeros(n, dtype=np.int64), 0.0, True)
    return lower, err


def bound_rows_known(kernel: ChainKernel, lo: np.ndarray, hi: np.ndarray, a_y: np.ndarray,
                     known_l: np.ndarray, known_u: np.ndarray, need_err: np.ndarray,
                     two_slopes: bool = True, alpha_steps: int | np.ndarray = 0,
                     alpha_lr: float = ALPHA_LR, crown_rows: bool = True,
                     known_rows: np.ndarray | None = None,
                     out: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`bound_rows` (a_x = 0) given known pre-activation bounds; also returns this box's.

    ``known_l`` / ``known_u`` (B, ``kernel.n_relu``, float32): valid bounds of every ReLU
    input on a box containing each box (its parent in branch and bound; -inf / +inf for
    none). The bounds returned are float32 too, each moved outward by 2^-22 of itself before
    the store, which round-to-nearest (at most 2^-24 of a normal number) cannot undo.
    ``two_slopes``: each output row is the better of CROWN's adaptive lower slopes and lower
    slope 0 at every unstable ReLU (both valid relaxations; see :func:`_one_box`), then
    raised by ``alpha_steps`` (one number, or one per box) alpha-CROWN steps of step size
    ``alpha_lr`` with the pre-activation bounds fixed (the alpha-CROWN part below: every lower
    slope in [0, 1] is a valid relaxation, so the best bound met is valid). Without
    ``crown_rows`` no CROWN pass refines the pre-activation bounds (IBP within the known
    ones: valid, and all there is to do when the known bounds are the box's own). Sound
    because intersecting valid bounds gives valid bounds; it pays because a neuron stable
    in the parent is stable in the child with no CROWN backward pass (on AllInOne.onnx cell
    boxes 8 bisections deep, 2.3x fewer backward rows). Returns (lower (B, m), float32 error
    (B, m), 0 where not ``need_err[i]``, pre_l, pre_u (B, n_relu) float32, lin (B, m,
    n_in + 1)): the caller that skips the error must use one valid on a containing box (the
    parent's is). ``lin[i, q]`` = (a, c) with a_y[q] N(x) >= a x + c on box i (exact network;
    its minimum over the box is ``lower``), so it also bounds the rows on any part of the box
    (the float64 rounding of that concretization is covered by the float32 margin, as here).

    Row-indexed form (a branch-and-bound store keeps one row per open box, so neither side needs
    a copy): with ``known_rows`` (B,), box i reads row ``known_rows[i]`` of ``known_l`` /
    ``known_u`` (any number of rows); with ``out = (out_l, out_u, out_rows)``, box i writes its
    bounds into row ``out_rows[i]`` of ``out_l`` / ``out_u`` (float32, C-contiguous, n_relu
    wide), and those arrays are what is returned as pre_l, pre_u. A row written may not be one
    read (boxes run in order, so a later box would read an earlier box's bounds, which are
    not valid for it): that is refused."""
    lo = np.ascontiguousarray(lo, dtype=np.float64)
    hi = np.ascontiguousarray(hi, dtype=np.float64)
    a_y = np.ascontiguousarray(np.atleast_2d(a_y), dtype=np.float64)
    n = lo.shape[0]
    shape = (n, kernel.n_relu)
    known_l = np.ascontiguousarray(known_l, dtype=np.float32)
    known_u = np.ascontiguousarray(known_u, dtype=np.float32)
    need_err = np.ascontiguousarray(need_err, dtype=np.bool_)
    if lo.shape != hi.shape or lo.ndim != 2 or lo.shape[1] != kernel.n_inputs:
        raise ValueError(f"boxes must be (B, {kernel.n_inputs}), got {lo.shape} / {hi.shape}")
    rows_in = np.arange(n) if known_rows is None else np.ascontiguousarray(known_rows,
                                                                            dtype=np.intp)
    n_known = known_l.shape[0] if known_rows is not None else n
    if (known_l.shape != (n_known, kernel.n_relu) or known_u.shape != known_l.shape
            or rows_in.shape != (n,) or need_err.shape != (n,)):
        raise ValueError(f"known bounds must be {shape} (or indexed by known_rows (B,)) and "
                         f"need_err ({n},)")
    if n and (rows_in.min() < 0 or rows_in.max() >= n_known):
        raise ValueError("known_rows must index rows of known_l / known_u")
    if out is None:
        out_l, out_u = np.empty(shape, np.float32), np.empty(shape, np.float32)
        rows_out = np.arange(n)
    else:
        out_l, out_u, rows_out = out
        rows_out = np.ascontiguousarray(rows_out, dtype=np.intp)
        for arr in (out_l, out_u):
            if (arr.dtype != np.float32 or not arr.flags.c_contiguous or arr.ndim != 2
                    or arr.shape[1] != kernel.n_relu):
                raise ValueError(f"out arrays must be C-contiguous float32 (N, {kernel.n_relu})")
        if rows_out.shape != (n,) or (n and (rows_out.min() < 0
                                             or rows_out.max() >= out_l.shape[0]
                                             or out_u.shape != out_l.shape)):
            raise ValueError("out_rows must index rows of out_l / out_u, one per box")
        # a bounds check of the buffers is enough: a store in place passes the same arrays
        shares = any(np.may_share_memory(o, k) for o in (out_l, out_u) for k in (known_l, known_u))
        if shares and np.intersect1d(rows_out, rows_in).size:
            raise ValueError("a box may not write a row of known bounds that a box reads")
    if a_y.shape[1] != kernel.n_outputs:
        raise ValueError("a_y must be (m, n_outputs)")
    a_x = np.zeros((a_y.shape[0], kernel.n_inputs))
    steps = np.ascontiguousarray(np.broadcast_to(np.asarray(alpha_steps, dtype=np.int64), (n,)))
    if np.any(steps < 0) or not (np.isfinite(alpha_lr) and alpha_lr > 0):
        raise ValueError("alpha_steps must be >= 0 and alpha_lr a finite number > 0")
    return _bound_boxes(*kernel.padded, _dgemm_address(), kernel.weights, kernel.biases, lo,
                        hi, a_y, a_x, known_l, known_u, rows_in, out_l, out_u, rows_out,
                        need_err, bool(two_slopes), steps, float(alpha_lr), bool(crown_rows))


# -- compiled part (module level, so numba caches the machine code in __pycache__) -----------
if _nb is not None:
    njit = _nb.njit(cache=True, nogil=True)
    vec, ivec = _types.float64[::1], _types.intp[::1]
    _mat = _types.float64[:, ::1]
else:                                    # pragma: no cover
    def njit(f):
        return f
    vec = ivec = _mat = None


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


def _f32_workspace(dims, m):
    """The buffers of :func:`_float32_error` for layer sizes ``dims`` and ``m`` rows."""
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


if _nb is not None:
    _f32_workspace = njit(_f32_workspace)


@njit
def _float32_error(w3, wt3, b2, dims, lo, hi, pre_l, pre_u, a_y, src, own, fws, total):
    """Float32 forward-error bound of the rows a_y N on the box into ``total`` (m,): the chain
    form of :func:`checker.float_margin.float32_error` (whose docstring holds the soundness
    argument), with the same arithmetic in the same order, in the buffers of
    :func:`_f32_workspace`. ``w3`` / ``wt3`` / ``b2`` / ``dims``: ``ChainKernel.padded``
    (|W| is taken on the fly: abs is exact); ``pre_l`` / ``pre_u`` (ReLU layer, neuron).

    Forward: per affine layer k the Higham bound gamma_(1 + live inputs) |W_k| (|x| + e) + |b|
    and the propagated error |W_k| e; a neuron is dead (error 0, not counted live) where
    u < -threshold. Backward: the interval Jacobian of each row from the output to the input,
    through the ReLUs as [min(J, 0), max(J, 0)] where the neuron may switch; the error is the
    sum over layers of max|J| times that layer's new error. A row that is the exact negation
    or copy of an earlier one has the same total: ``src`` (:func:`_mirror_rows`) names the
    row whose total it takes, ``own`` the rows computed."""
    d_off, t_off, deltas, threshs, v_a, v_b, dot, fwd, jl, jh, mw, ra, cols, total_own = fws
    n_aff = dims.size - 1
    n_in = lo.size
    for t in range(n_in):
        mag = max(abs(lo[t]), abs(hi[t]))
        e = _F32_U * mag
        deltas[t] = e
        v_a[t] = mag + e            # |x| + e and e of the layer input
        v_b[t] = e
    n_live = n_in
    n_prev = n_in
    for k in range(n_aff):
        n_k = dims[k + 1]
        fan_in = 1.0 + n_live
        gamma = fan_in * _F32_U / (1.0 - fan_in * _F32_U)
        for i in range(n_k):
            dot[i] = abs(b2[k, i])
            fwd[i] = 0.0
        for j in range(n_prev):
            va, vb = v_a[j], v_b[j]
            if va != 0.0 or vb != 0.0:
                for i in range(n_k):
                    x = abs(wt3[k, j, i])
                    dot[i] += x * va
                    fwd[i] += x * vb
        base = d_off[k + 1]
        for i in range(n_k):
            deltas[base + i] = gamma * dot[i]
        if k == n_aff - 1:
            break
        n_live = 0
        for i in range(n_k):
            e = fwd[i] + deltas[base + i]
            th = max(1e-3 * (abs(pre_l[k, i]) + abs(pre_u[k, i])) + 1e-9, e)
            threshs[t_off[k] + i] = th
            if pre_u[k, i] < -th:
                v_a[i] = 0.0
                v_b[i] = 0.0
            else:
                mag = max(pre_u[k, i], 0.0)
                v_a[i] = mag + e
                v_b[i] = e
                n_live += 1
        n_prev = n_k
    m = a_y.shape[0]
    n_own = own.size
    n_cur = a_y.shape[1]
    for q in range(n_own):
        total_own[q] = 0.0
        for t in range(n_cur):
            jl[q, t] = a_y[own[q], t]
            jh[q, t] = a_y[own[q], t]
    for k in range(n_aff - 1, -1, -1):
        base = d_off[k + 1]
        for q in range(n_own):
            acc = 0.0
            for t in range(n_cur):
                acc += max(abs(jl[q, t]), abs(jh[q, t])) * deltas[base + t]
            total_own[q] += acc
        n_next = dims[k]
        # the columns computed: every input for k = 0, else the parent neurons not dead
        n_cols = 0
        if k == 0:
            for i in range(n_next):
                cols[n_cols] = i
                n_cols += 1
        else:
            th_off = t_off[k - 1]
            for i in range(n_next):
                if not (pre_u[k - 1, i] < -threshs[th_off + i]):
                    cols[n_cols] = i
                    n_cols += 1
        for q in range(n_own):
            for i in range(n_next):
                mw[q, i] = 0.0
                ra[q, i] = 0.0
        # (mid @ |W|-rows, rad @ |W|) with mid, rad of [jl, jh]; zero rows add exact zeros
        for t in range(n_cur):
            for q in range(n_own):
                v = 0.5 * (jl[q, t] + jh[q, t])
                w = 0.5 * (jh[q, t] - jl[q, t])
                if v != 0.0 or w != 0.0:
                    for s in range(n_cols):
                        i = cols[s]
                        x = w3[k, t, i]
                        mw[q, i] += x * v
                        ra[q, i] += abs(x) * w
        for q in range(n_own):
            for i in range(n_next):
                jl[q, i] = mw[q, i] - ra[q, i]
                jh[q, i] = mw[q, i] + ra[q, i]
        n_cur = n_next
        if k == 0:
            break
        th_off = t_off[k - 1]
        for t in range(n_cur):
            th = threshs[th_off + t]
            if pre_l[k - 1, t] > th:
                continue
            if pre_u[k - 1, t] < -th:
                for q in range(n_own):
                    jl[q, t] = 0.0
                    jh[q, t] = 0.0
            else:
                for q in range(n_own):
                    jl[q, t] = min(jl[q, t], 0.0)
                    jh[q, t] = max(jh[q, t], 0.0)
    for q in range(n_own):
        acc = 0.0
        for t in range(n_in):
            acc += max(abs(jl[q, t]), abs(jh[q, t])) * deltas[t]
        total_own[q] += acc
    for q in range(m):
        for p in range(n_own):
            if own[p] == src[q]:
                total[q] = total_own[p]


# -- alpha-CROWN on the output pass (Xu et al. 2021) ----------------------------------------
# Kept in this module so that numba's cache of _one_box, which calls it, is rebuilt whenever
# it changes (numba keys a cached function on its own file only).
#
# _one_box bounds each output row with CROWN's lower slopes at the unstable
# ReLUs (adaptive, and all-zero; the better of the two). Here, with every pre-activation bound
# of the box fixed, the lower slope of each unstable neuron becomes a free parameter
# alpha in [0, 1], one per (row, neuron), and a few projected Adam steps move them up the exact
# (sub)gradient of the row's lower bound; the best bound met is kept, with its line.
#
# Why it is sound: for a neuron with l < 0 < u and any alpha in [0, 1], alpha z <= relu(z) for
# every z in [l, u] (z >= 0: alpha z <= z; z < 0: alpha z <= 0), so each alpha vector is a
# valid lower relaxation and the backward pass through it gives a valid linear lower bound
# ``a x + c <= row(x)`` on the box, exactly as CROWN's own slopes do (which are two such alpha
# vectors: the start of the search). The search only decides *which* valid bound is returned;
# its float64 rounding is the same kind the caller's float32 margin already covers.
#
# Gradient (reverse mode through the backward pass, a forward sweep over the layers): with
# ``A_j`` the rows' coefficients on the outputs of ReLU layer j and ``P_j`` those on its
# inputs, the bound is ``const + sum_t a0_t c_t - |a0_t| r_t``; ``dB/da0 = c - sign(a0) r``,
# ``dB/dP_j = b_j + W_j dB/dA_{j-1}`` (dB/dA_{-1} = dB/da0), ``dB/dA_j = dB/dP_j * slope +
# [A_j < 0] t_j`` (t: upper intercept) and ``dB/dalpha_j = dB/dP_j * A_j`` where ``A_j >= 0``
# at an unstable neuron (0 elsewhere).
#
# Glossary: alive[j] = neurons of ReLU j with u > 0 (positions s index them); gathered[j] =
# affine j restricted to alive[j] rows and alive[j - 1] columns (all inputs for j = 0).

_BETA1, _BETA2, _EPS = 0.9, 0.999, 1e-12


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
def _mirror_rows(a_y):
    """src[q]: the first row p <= q with a_y[q] == a_y[p] or a_y[q] == -a_y[p] exactly."""
    m = a_y.shape[0]
    src = np.arange(m)
    for q in range(m):
        for p in range(q):
            if src[p] != p:
                continue
            same, neg = True, True
            for t in range(a_y.shape[1]):
                same = same and a_y[q, t] == a_y[p, t]
                neg = neg and a_y[q, t] == -a_y[p, t]
            if same or neg:
                src[q] = p
                break
    return src


# -- the per-box pass, in buffers allocated once per call ------------------------------------
# Why buffers: a box's arithmetic is small (a few dozen live neurons per layer), so what a box
# costs is mostly per-operation overhead; with per-layer arrays and typed lists each box made
# ~200 allocations and as many reference-count updates. Here every per-layer quantity is a row
# of a 2-D buffer (``pre_l[k, i]``, ``alive[k, s]``), each gathered matrix a slice of one flat
# buffer, and the backward passes alternate between two preallocated buffers, their products
# by the BLAS call that ``a @ b`` makes into a fresh array (:func:`_gemm`); every loop keeps
# the arithmetic and its order, so the numbers are those of per-layer arrays.
#
# Glossary (per box): n_k = dims[k + 1] neurons in ReLU layer k; ``alive[k, :n_alive[k]]`` its
# neurons with upper slope > 0 (positions s index them); gathered k = affine k restricted to
# those rows and to the live neurons of ReLU k - 1 (all inputs for k = 0), stored row-major at
# ``gbuf[goff[k]:]``; ``rlo`` / ``rlo0`` / ``rup`` / ``rt``: CROWN's adaptive lower slope, the
# zero lower slope, the upper slope and the upper intercept of each neuron.


def _workspace(dims, m_out, dgemm):
    """The buffers of :func:`_one_box` for a chain with layer sizes ``dims`` (n_in first)
    and ``m_out`` output rows (see the glossary above); ``dgemm``: the BLAS dgemm's address
    (:func:`_gemm`)."""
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


if _nb is not None:
    _workspace = njit(_workspace)


@njit
def _gemm(x, y, out, m, k, n, blas):
    """out (m, n) = x (m, k) @ y (k, n), C-contiguous float64 at the addresses x, y, out:
    the very call numba's ``np.dot(x, y, out)`` makes for m, n > 1, to scipy's BLAS dgemm (C
    order read as Fortran order, so out^T = y^T x^T: dgemm('n', 'n', n, m, k, 1, y, n, x, k,
    0, out, n)), so the numbers are np.dot's; without the array views np.dot needs, which
    on these small products cost as much as the product. ``blas`` = (dgemm's address, int32
    (6,), [1.0, 0.0], b'n'): the function and its Fortran arguments' storage."""
    address, ints, ab, trans = blas
    ints[0], ints[1], ints[2], ints[3], ints[4], ints[5] = n, m, k, n, k, n
    pi, pab, pt = np.uint64(ints.ctypes.data), np.uint64(ab.ctypes.data), np.uint64(
        trans.ctypes.data)
    _call_at(address, (pt, pt, pi, pi + np.uint64(4), pi + np.uint64(8), pab, np.uint64(y),
                       pi + np.uint64(12), np.uint64(x), pi + np.uint64(16), pab + np.uint64(8),
                       np.uint64(out), pi + np.uint64(20)))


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
def _layer_lists(ws, dims):
    """The per-layer arrays of the box as typed lists (what the alpha-CROWN part reads; the
    slopes of dead neurons are left unset, and that part reads live neurons only)."""
    pre_l, _, rlo, rlo0, rup, rt, alive, n_alive, gbuf, goff = ws[:10]
    n_in = dims[0]
    pl, lo_s, lo0_s, up_s, up_t = (List.empty_list(vec), List.empty_list(vec),
                                   List.empty_list(vec), List.empty_list(vec),
                                   List.empty_list(vec))
    live, gathered = List.empty_list(ivec), List.empty_list(_types.float64[:, ::1])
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
def _one_box(w3, wt3, b2, dims, biases, lo, hi, a_y, a_x, wy, cy, known_l, known_u, need_err,
             pre_out_l, pre_out_u, lin_out, low_out, err_out, two_slopes, alpha_steps, alpha_lr,
             crown_rows, ws, mirror, fws):
    """Row lower bounds into ``low_out`` (m,) and the float32 error into ``err_out`` (m,) of
    one box: see the module docstring.

    ``known_l`` / ``known_u`` (flat over the ReLU layers, -inf / +inf where nothing is known)
    are valid pre-activation bounds on a box containing this one; they are intersected with
    IBP before CROWN, so a neuron they make stable needs no backward pass. The final
    pre-activation bounds are written to ``pre_out_l`` / ``pre_out_u`` (same layout). With
    ``need_err`` False the float32 error is not computed (0). ``lin_out`` (m, n_in + 1) gets
    each row's linear lower bound over the box: coefficients, then constant. With
    ``two_slopes`` the output rows are also bounded with lower slope 0 at every unstable
    ReLU (another valid relaxation) and each row keeps the better of the two bounds; with
    ``alpha_steps`` > 0 the better one is then raised further by that many alpha-CROWN
    steps on the output pass (the alpha-CROWN part above, intermediate bounds fixed). Without
    ``crown_rows`` the pre-activation bounds are IBP intersected with the known ones only (no
    CROWN pass per unstable neuron: for re-bounding a box whose own bounds are known).
    ``wy`` / ``cy``: a_y times the last affine's weights / bias (the same for every box);
    ``ws``: :func:`_workspace`; ``mirror`` = (src, own) of :func:`_mirror_rows` on a_y and
    ``fws`` :func:`_f32_workspace`, for the float32 error."""
    (pre_l, pre_u, rlo, rlo0, rup, rt, alive, n_alive, gbuf, goff, src, buf_a, buf_b, nxt,
     cst, cst_z, cst_top, bnd, cv, rv, ctr, rad, pc, pr, unstable, a0, use_zero, blas, row_sum,
     col_major) = ws
    layers = (alive, n_alive, rup, rt, gbuf, goff, blas, row_sum, col_major)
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
            # to float32 rounded outward (see bound_rows_known), and never outside the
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
    # rows on the output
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
    if alpha_steps > 0:
        pl, lo_s, lo0_s, up_s, up_t, live, gathered = _layer_lists(ws, dims)
        a_top = np.empty((m, cols))
        for q in range(m):
            for s in range(cols):
                a_top[q, s] = src[q * cols + s]
        _alpha_output_pass(a_top, cst_top[:m].copy(), top, gathered, biases, live, pl, lo_s,
                          lo0_s, use_zero[:m].copy(), up_s, up_t, cv, rv, a_x, alpha_steps,
                          alpha_lr, low_out, a0[:m * n_in].reshape((m, n_in)), cst[:m])
    for q in range(m):
        for t in range(n_in):
            lin_out[q, t] = a0[q * n_in + t]
        lin_out[q, n_in] = cst[q]
    if not need_err:
        for q in range(m):
            err_out[q] = 0.0
        return
    _float32_error(w3, wt3, b2, dims, lo, hi, pre_l, pre_u, a_y, mirror[0], mirror[1], fws,
                   err_out)


@njit
def _boxes(w3, wt3, b2, dims, dgemm, weights, biases, lo, hi, a_y, a_x,
           known_l, known_u, known_rows, pre_l, pre_u, out_rows, need_err, two_slopes,
           alpha_steps, alpha_lr, crown_rows):
    """:func:`_one_box` for every box (B, n): box i reads row known_rows[i] of known_* and
    writes row out_rows[i] of pre_*; need_err and alpha_steps (B,)."""
    n = lo.shape[0]
    m = a_y.shape[0]
    lower, err = np.empty((n, m)), np.empty((n, m))
    lin = np.empty((n, m, lo.shape[1] + 1))
    last = len(weights) - 1
    wy, cy = a_y @ weights[last], a_y @ biases[last]
    ws = _workspace(dims, m, dgemm)
    src = _mirror_rows(a_y)
    own = np.nonzero(src == np.arange(m))[0]
    fws = _f32_workspace(dims, own.size)
    for i in range(n):
        _one_box(w3, wt3, b2, dims, biases, lo[i], hi[i], a_y, a_x, wy, cy,
                 known_l[known_rows[i]], known_u[known_rows[i]], need_err[i],
                 pre_l[out_rows[i]], pre_u[out_rows[i]], lin[i], lower[i], err[i],
                 two_slopes, alpha_steps[i], alpha_lr, crown_rows, ws, (src, own), fws)
    return lower, err, pre_l, pre_u, lin


def _bound_boxes(*args):
    """The compiled entry point (a seam for tests and profilers)."""
    return _boxes(*args)
