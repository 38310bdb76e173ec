"""Enclosures of e^{Ar}, ∫₀ʳ e^{As} ds and the time-interval correction terms (Taylor + remainder).

Paper step: the linear part of the conservative linearization (Althoff, Stursberg, Buss, CDC
2008, sec. IV; Girard, HSCC 2005, sec. 3; CORA ``linReach``/``priv_correctionMatrixState``),
with η = ``taylor_terms`` = 4 and r = 0.01 s by default.

With a = ‖A‖∞·r and E = Σ_{i>η} aⁱ/i! ≤ a^{η+1}/(η+1)! / (1 - a/(η+2)) (a geometric tail bound,
valid for a < η+2; we require a ≤ (η+2)/2), every entry of every tail matrix is at most E:

- e^{Ar} ∈ Σ_{i≤η} (Ar)ⁱ/i! ± E                                              (``exp``, ``exp_rad``)
- T(r) = ∫₀ʳ e^{As} ds ∈ Σ_{i≤η} Aⁱ r^{i+1}/(i+1)! ± r·E                  (``integral``, ``…_rad``)
- homogeneous time-interval correction, for all t ∈ [0, r]:
  e^{At}y₀ - y₀ - (t/r)(e^{Ar} - I)y₀ = Σ_{i≥2} (tⁱ - t r^{i-1}) Aⁱ/i! y₀ with
  tⁱ - t r^{i-1} ∈ [-γᵢ rⁱ, 0], γᵢ = i^{-1/(i-1)} - i^{-i/(i-1)}; so |…| ≤ F·|y₀|,
  F = Σ_{2≤i≤η} γᵢ rⁱ |A|ⁱ/i! + E                                                 (``corr_state``)
- constant-input correction T(t)c - (t/r)T(r)c: |…| ≤ F̃·|c|,
  F̃ = Σ_{2≤i≤η+1} γᵢ rⁱ |A|^{i-1}/i! + r·E                                        (``corr_input``)
- time-varying input w(s) ∈ V, 0 ∈ V: ∫₀ʳ e^{A(r-s)}w(s) ds ∈ r·V ⊕ box(P·|V|),
  P = Σ_{1≤i≤η} |A|ⁱ r^{i+1}/(i+1)! + r·E                                      (``input_higher``)

(|Aⁱ| ≤ |A|ⁱ entrywise, so the absolute bounds use powers of |A|.)

Why sound in float64: the polynomial parts are evaluated in float; their rounding error is below
1e-14 of Σ|A|ⁱrⁱ/i! (η+2 terms of small products), and we add 1e-12 times that magnitude to the
radii. The absolute-value bounds (F, F̃, P) are inflated by a relative 1e-10 plus a denormal floor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["TaylorEnclosure", "TaylorCoefficients", "taylor_enclosure"]

_REL = 1e-12


def _gamma(i: int) -> float:
    """γᵢ = i^{-1/(i-1)} - i^{-i/(i-1)} (> 0), rounded up: -min over t ∈ [0, r] of (tⁱ - t r^{i-1})/rⁱ."""
    return (i ** (-1.0 / (i - 1)) - i ** (-i / (i - 1.0))) * (1.0 + 1e-12)


@dataclass(frozen=True, eq=False)
class TaylorCoefficients:
    """Scalar weights of the matrix powers, fixed per (r, η): rows = outputs, columns = powers."""

    r: float
    terms: int
    signed: np.ndarray    # (2, η+1): exp, integral (on Aⁱ)
    absolute: np.ndarray  # (5, η+1): mag_exp, mag_int, corr_state, corr_input, input_higher (on |A|ⁱ)
    stacked: np.ndarray   # (7, η+1): both

    @classmethod
    def make(cls, r: float, terms: int) -> TaylorCoefficients:
        """Coefficients for step r and η = terms."""
        p = terms + 1
        signed = np.zeros((2, p))
        absolute = np.zeros((5, p))
        for i in range(terms + 1):
            signed[0, i] = r ** i / math.factorial(i)
            signed[1, i] = r ** (i + 1) / math.factorial(i + 1)
        absolute[0], absolute[1] = signed[0], signed[1]
        for i in range(2, terms + 1):
            absolute[2, i] = _gamma(i) * r ** i / math.factorial(i)
        for i in range(2, terms + 2):
            absolute[3, i - 1] = _gamma(i) * r ** i / math.factorial(i)
        absolute[4, 1:terms + 1] = signed[1, 1:terms + 1]
        return cls(r, terms, signed, absolute, np.concatenate([signed, absolute]))


@dataclass(frozen=True, eq=False)
class TaylorEnclosure:
    """The matrices of one linear step: ``exp`` is numpy (it maps the generators); the rest are
    nested lists of floats (n×n), ``*_rad``, ``corr_*`` and ``input_higher`` entrywise ≥ 0."""

    exp: np.ndarray
    exp_list: list[list[float]]
    exp_abs: list[list[float]]
    exp_rad: list[list[float]]
    integral: list[list[float]]
    integral_abs: list[list[float]]
    integral_rad: list[list[float]]
    corr_state: list[list[float]]
    corr_input: list[list[float]]
    input_higher: list[list[float]]


def taylor_enclosure(a_mat: np.ndarray, coef: TaylorCoefficients) -> TaylorEnclosure | None:
    """Enclosures for ẏ = A y + c + w over one step; None if ‖A‖r is too large for the tail bound."""
    n = a_mat.shape[0]
    r, terms = coef.r, coef.terms
    abs_a = np.abs(a_mat)
    a_norm = float(abs_a.sum(axis=1).max()) * r * (1.0 + 1e-12)
    if not math.isfinite(a_norm) or a_norm > 0.5 * (terms + 2):
        return None
    tail = a_norm ** (terms + 1) / math.factorial(terms + 1) / (1.0 - a_norm / (terms + 2))
    tail = tail * (1.0 + 1e-10) + 1e-300
    # powers of the block matrix diag(A, |A|): one small matmul per power
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = a_mat
    m[n:, n:] = abs_a
    pw = np.empty((terms + 1, 2 * n, 2 * n))
    pw[0] = np.eye(2 * n)
    for i in range(1, terms + 1):
        np.matmul(pw[i - 1], m, out=pw[i])
    both = (coef.stacked @ pw.reshape(terms + 1, 4 * n * n)).reshape(7, 2 * n, 2 * n)
    out = np.empty((9, n, n))
    out[:2] = both[:2, :n, :n]
    rt = r * tail
    # rows: exp_rad, integral_rad, corr_state, corr_input, input_higher (see the module docstring)
    scale = np.array([_REL, _REL, 1.0 + 1e-10, 1.0 + 1e-10, 1.0 + 1e-10])
    offset = np.array([tail, rt, tail * (1.0 + 1e-10) + 1e-300, rt * (1.0 + 1e-10) + 1e-300,
                       rt * (1.0 + 1e-10) + 1e-300])
    out[2:7] = both[2:, n:, n:] * scale[:, None, None] + offset[:, None, None]
    np.abs(out[:2], out=out[7:])
    m_ = out.tolist()
    return TaylorEnclosure(exp=out[0], exp_list=m_[0], exp_abs=m_[7], exp_rad=m_[2],
                           integral=m_[1], integral_abs=m_[8], integral_rad=m_[3],
                           corr_state=m_[4], corr_input=m_[5], input_higher=m_[6])
