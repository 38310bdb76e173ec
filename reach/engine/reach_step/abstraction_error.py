"""Lagrange remainder of the abstraction error (Althoff, Stursberg, Buss, CDC 2008, eq. (8)).

Paper step: inside the one-step reachability of the closed loop, the nonlinear plant is replaced
by its linearization at w* = (x*, φ*) plus an error L(t) that is bounded over the time-interval
set. With w = (x, φ) and Δw = w - w*, Taylor's theorem with Lagrange remainder gives, per state i,

    f_i(w) = f_i(w*) + ∇f_i(w*)·Δw + ½ Δwᵀ H_i(ξ) Δw,   ξ on the segment [w*, w],

so L_i ∈ ½ Σ_j [H_ijj]·[Δw_j]² + Σ_{j<k} [H_ijk]·[Δw_j]·[Δw_k] when [H] bounds the Hessians over a
box holding the whole segment (the caller passes the hull of w* and the set) and [Δw] bounds Δw.
The plant lists only the entries that can be non-zero (``DifferentiablePlant.hessian_bounds``).

Why sound: interval arithmetic over those enclosures, with squares taken as squares (the
interval [a]² still contains every Δw_j²), and a final widening of 1e-10 of the summed
magnitudes plus a denormal floor, which covers the float rounding of the few products and sums
(each of relative error 2^-53).
"""
from __future__ import annotations

from collections.abc import Sequence

__all__ = ["lagrange_remainder"]

_INF = float("inf")


def _mul(a_lo: float, a_hi: float, b_lo: float, b_hi: float) -> tuple[float, float]:
    """Interval product (round to nearest; the caller widens)."""
    p = (a_lo * b_lo, a_lo * b_hi, a_hi * b_lo, a_hi * b_hi)
    return min(p), max(p)


def _square(lo: float, hi: float) -> tuple[float, float]:
    """{x² : x ∈ [lo, hi]}."""
    a, b = lo * lo, hi * hi
    return (0.0 if lo <= 0.0 <= hi else min(a, b)), max(a, b)


def lagrange_remainder(hessian: Sequence[tuple[int, int, int, float, float]], n: int,
                       dw_lo: Sequence[float], dw_hi: Sequence[float]
                       ) -> tuple[list[float], list[float]]:
    """Bounds (lo, hi) of ½ Δwᵀ H_i Δw, i < n, for the sparse Hessian bounds and Δw ∈ [dw_lo, dw_hi]."""
    for v in dw_lo:
        if not -_INF < v < _INF:
            return [-_INF] * n, [_INF] * n
    for v in dw_hi:
        if not -_INF < v < _INF:
            return [-_INF] * n, [_INF] * n
    lo = [0.0] * n
    hi = [0.0] * n
    mag = [0.0] * n
    for i, j, k, h_lo, h_hi in hessian:
        if not (-_INF < h_lo <= h_hi < _INF):
            return [-_INF] * n, [_INF] * n
        if j == k:
            p_lo, p_hi = _square(dw_lo[j], dw_hi[j])
            t_lo, t_hi = _mul(h_lo, h_hi, p_lo, p_hi)
            t_lo, t_hi = 0.5 * t_lo, 0.5 * t_hi
        else:
            p_lo, p_hi = _mul(dw_lo[j], dw_hi[j], dw_lo[k], dw_hi[k])
            t_lo, t_hi = _mul(h_lo, h_hi, p_lo, p_hi)
        lo[i] += t_lo
        hi[i] += t_hi
        mag[i] += abs(t_lo) + abs(t_hi)
    for i in range(n):
        s = 1e-10 * mag[i] + 1e-300
        lo[i] -= s
        hi[i] += s
    return lo, hi
