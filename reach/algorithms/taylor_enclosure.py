"""Enclosures of e^{Ar}, ∫₀ʳ e^{As} ds and the time-interval correction terms (Taylor + remainder).

Paper step: the linear part of the conservative linearization (Althoff, Stursberg, Buss, CDC
2008, sec. IV; Girard, HSCC 2005, sec. 3; CORA ``linReach``/``priv_correctionMatrixState``),
with η = ``taylor_terms`` = 4 and r = 0.01 s by default.

With a = ‖A‖∞·r and E = Σ_{i>η} aⁱ/i! ≤ a^{η+1}/(η+1)! / (1 - a/(η+2)) (a geometric tail bound,
valid for a < η+2; we require a ≤ (η+2)/2), every entry of every tail matrix is at most E:

- e^{Ar} ∈ Σ_{i≤η} (Ar)ⁱ/i! ± E                                              (``exp``, ``exp_rad``)
- T(r) = ∫₀ʳ e^{As} ds ∈ Σ_{i≤η} Aⁱ r^{i+1}/(i+1)! ± r·E                         (``integral``, …)
- homogeneous time-interval correction, for all t ∈ [0, r]:
  e^{At}y₀ - y₀ - (t/r)(e^{Ar} - I)y₀ = Σ_{i≥2} (tⁱ - t r^{i-1}) Aⁱ/i! y₀ with
  tⁱ - t r^{i-1} ∈ [(i^{-i/(i-1)} - i^{-1/(i-1)}) rⁱ, 0]; so |…| ≤ F·|y₀|,
  F = Σ_{2≤i≤η} |γᵢ| rⁱ |A|ⁱ/i! + E                                               (``corr_state``)
- constant-input correction T(t)c - (t/r)T(r)c: |…| ≤ F̃·|c|,
  F̃ = Σ_{2≤i≤η+1} |γᵢ| rⁱ |A|^{i-1}/i! + r·E                                      (``corr_input``)
- time-varying input w(s) ∈ V, 0 ∈ V: ∫₀ʳ e^{A(r-s)}w(s) ds ∈ r·V ⊕ box(P·|V|),
  P = Σ_{1≤i≤η} |A|ⁱ r^{i+1}/(i+1)! + r·E                                        (``input_higher``)

Why sound in float64: the polynomial parts are evaluated in float; their rounding error is below
1e-14 of Σ|A|ⁱrⁱ/i! (at most η+1 terms of 2x2..nxn products), and we add 1e-12 times that
magnitude to the radii. The absolute-value bounds (F, F̃, P, E) are inflated by a relative 1e-10.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["TaylorEnclosure", "taylor_enclosure"]

_REL = 1e-12


@dataclass(frozen=True, eq=False)
class TaylorEnclosure:
    """The matrices of one linear step; ``*_rad`` and ``corr_*``/``input_higher`` are ≥ 0."""

    exp: np.ndarray
    exp_rad: np.ndarray
    integral: np.ndarray
    integral_rad: np.ndarray
    corr_state: np.ndarray
    corr_input: np.ndarray
    input_higher: np.ndarray


def _gamma_abs(i: int) -> float:
    """|i^{-i/(i-1)} - i^{-1/(i-1)}|, rounded up (the min of tⁱ - t r^{i-1} over [0, r], / rⁱ)."""
    return (i ** (-1.0 / (i - 1)) - i ** (-i / (i - 1.0))) * (1.0 + 1e-12)


def taylor_enclosure(a_mat: np.ndarray, r: float, terms: int) -> TaylorEnclosure | None:
    """Enclosures for ẏ = A y + c + w over one step r; None if ‖A‖r is too large for the tail."""
    n = a_mat.shape[0]
    a_norm = float(np.abs(a_mat).sum(axis=1).max()) * r * (1.0 + 1e-12)
    if not math.isfinite(a_norm) or a_norm > 0.5 * (terms + 2):
        return None
    tail = a_norm ** (terms + 1) / math.factorial(terms + 1) / (1.0 - a_norm / (terms + 2))
    tail = tail * (1.0 + 1e-10) + 1e-300
    abs_a = np.abs(a_mat)
    power = np.eye(n)            # Aⁱ
    abs_power = np.eye(n)        # |A|ⁱ (≥ |Aⁱ|)
    exp = np.eye(n)
    integral = np.eye(n) * r
    mag_exp = np.eye(n)
    mag_int = np.eye(n) * r
    corr_state = np.zeros((n, n))
    corr_input = np.zeros((n, n))
    input_higher = np.zeros((n, n))
    for i in range(1, terms + 2):
        prev_abs = abs_power
        if i <= terms:
            power = power @ a_mat
            abs_power = abs_power @ abs_a
            ri = r ** i / math.factorial(i)
            ri1 = r ** (i + 1) / math.factorial(i + 1)
            exp = exp + power * ri
            integral = integral + power * ri1
            mag_exp = mag_exp + abs_power * ri
            mag_int = mag_int + abs_power * ri1
            input_higher = input_higher + abs_power * ri1
            if i >= 2:
                corr_state = corr_state + _gamma_abs(i) * abs_power * ri
        if i >= 2:
            corr_input = corr_input + _gamma_abs(i) * prev_abs * (r ** i / math.factorial(i))
    inflate = 1.0 + 1e-10
    return TaylorEnclosure(
        exp=exp,
        exp_rad=tail + _REL * mag_exp,
        integral=integral,
        integral_rad=r * tail + _REL * mag_int,
        corr_state=(corr_state + tail) * inflate,
        corr_input=(corr_input + r * tail) * inflate,
        input_higher=(input_higher + r * tail) * inflate,
    )
