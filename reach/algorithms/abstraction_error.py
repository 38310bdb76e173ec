"""Lagrange remainder of the abstraction error (Althoff, Stursberg, Buss, CDC 2008, eq. (8)).

Paper step: inside the one-step reachability of the closed loop, the nonlinear plant is replaced
by its linearization at w* = (x*, φ*) plus an error L(t) that is bounded over the time-interval
set. With w = (x, φ) and Δw = w - w*, Taylor's theorem with Lagrange remainder gives, per state i,

    f_i(w) = f_i(w*) + ∇f_i(w*)·Δw + ½ Δwᵀ H_i(ξ) Δw,   ξ on the segment [w*, w],

so L_i ∈ ½ Σ_j [H_ijj]·[Δw_j]² + Σ_{j<k} [H_ijk]·[Δw_j]·[Δw_k] when [H] bounds the Hessians over a
box holding the whole segment (the caller passes the hull of w* and the set) and [Δw] bounds Δw.

Why sound: interval arithmetic over those enclosures, with the squares taken as squares (an
interval [a]² ⊆ [a]·[a] still contains every Δw_j²), and a final relative widening of 1e-10 of
the magnitudes plus a denormal floor, which covers the float rounding of the at most (n+1)² + 1
products and sums (relative error below 1e-14).
"""
from __future__ import annotations

import numpy as np

__all__ = ["lagrange_remainder"]


def lagrange_remainder(hessian_bounds: np.ndarray, dw_lo: np.ndarray, dw_hi: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Bounds (lo, hi), each (n,), of ½ Δwᵀ H_i Δw over H ∈ hessian_bounds (n, m, m, 2), Δw ∈ box."""
    if not (np.all(np.isfinite(hessian_bounds)) and np.all(np.isfinite(dw_lo))
            and np.all(np.isfinite(dw_hi))):
        n = hessian_bounds.shape[0]
        return np.full(n, -np.inf), np.full(n, np.inf)
    # products [Δw_j]·[Δw_k] with the diagonal as squares
    c = np.stack([np.multiply.outer(dw_lo, dw_lo), np.multiply.outer(dw_lo, dw_hi),
                  np.multiply.outer(dw_hi, dw_lo), np.multiply.outer(dw_hi, dw_hi)])
    p_lo, p_hi = c.min(axis=0), c.max(axis=0)
    sq_hi = np.maximum(dw_lo * dw_lo, dw_hi * dw_hi)
    sq_lo = np.where((dw_lo <= 0) & (dw_hi >= 0), 0.0, np.minimum(dw_lo * dw_lo, dw_hi * dw_hi))
    m = dw_lo.shape[0]
    diag = np.arange(m)
    p_lo[diag, diag], p_hi[diag, diag] = sq_lo, sq_hi
    # weights: ½ on the diagonal, 1 on j < k, 0 below (H is symmetric)
    w = np.triu(np.ones((m, m)), 1) + 0.5 * np.eye(m)
    h_lo, h_hi = hessian_bounds[..., 0], hessian_bounds[..., 1]
    t = np.stack([h_lo * p_lo, h_lo * p_hi, h_hi * p_lo, h_hi * p_hi])
    t_lo, t_hi = t.min(axis=0) * w, t.max(axis=0) * w
    lo, hi = t_lo.sum(axis=(1, 2)), t_hi.sum(axis=(1, 2))
    slack = 1e-10 * (np.abs(t_lo).sum(axis=(1, 2)) + np.abs(t_hi).sum(axis=(1, 2))) + 1e-300
    return lo - slack, hi + slack
