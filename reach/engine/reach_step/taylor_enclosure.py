"""Enclosures of e^{Ar}, ∫₀ʳ e^{As} ds and the time-interval correction terms (Taylor + remainder).

Paper step: the linear part of the conservative linearization (Althoff, Stursberg, Buss, CDC
2008, sec. IV; Girard, HSCC 2005, sec. 3; CORA ``linReach``/``priv_correctionMatrixState``),
with η = ``taylor_terms`` = 4 and r = 0.01 s by default.

With ν = ‖A‖∞, a = ν·r and E = Σ_{i>η} aⁱ/i! ≤ a^{η+1}/(η+1)! / (1 - a/(η+2)) (a geometric tail
bound, valid for a < η+2; we require a ≤ (η+2)/2), every entry of every tail matrix is at most
E, and every entry of |A|ᵏ is at most νᵏ (an entry is at most its row sum):

- e^{Ar} ∈ Σ_{i≤η} (Ar)ⁱ/i! ± E                                              (``exp``, ``exp_rad``)
- T(r) = ∫₀ʳ e^{As} ds ∈ Σ_{i≤η} Aⁱ r^{i+1}/(i+1)! ± r·E                  (``integral``, ``…_rad``)
- homogeneous time-interval correction, for all t ∈ [0, r]:
  e^{At}y₀ - y₀ - (t/r)(e^{Ar} - I)y₀ = Σ_{i≥2} (tⁱ - t r^{i-1}) Aⁱ/i! y₀ with
  tⁱ - t r^{i-1} ∈ [-γᵢ rⁱ, 0], γᵢ = i^{-1/(i-1)} - i^{-i/(i-1)}; so |…| ≤ F·|y₀|, every entry
  of F being Σ_{2≤i≤η} γᵢ rⁱ νⁱ/i! + E                                            (``corr_state``)
- constant-input correction T(t)c - (t/r)T(r)c: |…| ≤ F̃·|c|,
  F̃ = γ₂ r²/2·|A| + Σ_{3≤i≤η+1} γᵢ rⁱ ν^{i-1}/i! + r·E                             (``corr_input``)
- time-varying input w(s) ∈ V, 0 ∈ V: ∫₀ʳ e^{A(r-s)}w(s) ds ∈ r·V ⊕ box(P·|V|),
  P = r²/2·|A| + Σ_{2≤i≤η} r^{i+1} νⁱ/(i+1)! + r·E                              (``input_higher``)

The first-order parts keep the structure of |A|; the higher orders (relative size ν·r ≈ 1e-2 and
below) use the scalar bound, which costs nothing measurable and keeps the step cheap.

Why sound in float64: the polynomials are evaluated in float with at most 4η products and sums
per entry; their rounding error is below 1e-14·Σ νⁱrⁱ/i! ≤ 1e-14·e^{νr}, and we add
1e-12·e^{νr} (and r times that for T) to the radii. The other bounds are inflated by a relative
1e-10 plus a denormal floor.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from reach.sets.rounding import REL as _REL
__all__ = ["TaylorEnclosure", "TaylorCoefficients", "taylor_enclosure"]

_INFL = 1.0 + 1e-10


def _gamma(i: int) -> float:
    """γᵢ = i^{-1/(i-1)} - i^{-i/(i-1)} (> 0), rounded up: -min over t ∈ [0, r] of (tⁱ - t r^{i-1})/rⁱ."""
    return (i ** (-1.0 / (i - 1)) - i ** (-i / (i - 1.0))) * (1.0 + 1e-12)


@dataclass(frozen=True, eq=False)
class TaylorCoefficients:
    """Scalar weights fixed per (r, η); ``*_nu[k]`` multiplies νᵏ."""

    r: float
    terms: int
    exp: tuple[float, ...]        # rⁱ/i!, i = 0..η
    integral: tuple[float, ...]   # r^{i+1}/(i+1)!
    corr_state_nu: tuple[float, ...]
    corr_input_nu: tuple[float, ...]
    input_higher_nu: tuple[float, ...]
    corr_input_first: float       # γ₂ r²/2
    input_higher_first: float     # r²/2

    @classmethod
    def make(cls, r: float, terms: int) -> TaylorCoefficients:
        """Coefficients for step r and η = terms."""
        f = math.factorial
        p = terms + 1
        exp = tuple(r ** i / f(i) for i in range(p))
        integral = tuple(r ** (i + 1) / f(i + 1) for i in range(p))
        cs = [0.0] * p
        for i in range(2, terms + 1):
            cs[i] = _gamma(i) * r ** i / f(i)
        ci = [0.0] * p
        for i in range(3, terms + 2):
            ci[i - 1] = _gamma(i) * r ** i / f(i)
        ih = [0.0] * p
        for i in range(2, terms + 1):
            ih[i] = r ** (i + 1) / f(i + 1)
        return cls(r, terms, exp, integral, tuple(cs), tuple(ci), tuple(ih),
                   _gamma(2) * r * r / 2.0, r * r / 2.0)


@dataclass(frozen=True, eq=False)
class TaylorEnclosure:
    """The matrices of one linear step: ``exp`` (numpy) maps the generators; the rest are nested
    lists of floats (n×n); ``*_rad``, ``corr_*`` and ``input_higher`` are entrywise ≥ 0."""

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


def _poly(c: tuple[float, ...], x: float) -> float:
    """Σ c_k x^k (Horner)."""
    s = 0.0
    for ck in reversed(c):
        s = s * x + ck
    return s


def taylor_enclosure(a_mat: np.ndarray | list[list[float]], coef: TaylorCoefficients
                     ) -> TaylorEnclosure | None:
    """Enclosures for ẏ = A y + c + w over one step; None if ‖A‖r is too large for the tail bound."""
    a = a_mat.tolist() if isinstance(a_mat, np.ndarray) else a_mat
    n = len(a)
    rn = range(n)
    r, terms = coef.r, coef.terms
    abs_a = [[abs(v) for v in row] for row in a]
    nu = max(sum(row) for row in abs_a) * (1.0 + 1e-12)
    an = nu * r
    if not math.isfinite(an) or an > 0.5 * (terms + 2):
        return None
    tail = an ** (terms + 1) / math.factorial(terms + 1) / (1.0 - an / (terms + 2))
    tail = tail * _INFL + 1e-300
    # Σ cᵢ Aⁱ for both signed series, powers by repeated products
    ce, ci = coef.exp, coef.integral
    exp = [[ce[0] if i == j else 0.0 for j in rn] for i in rn]
    integ = [[ci[0] if i == j else 0.0 for j in rn] for i in rn]
    p = a
    for k in range(1, terms + 1):
        if k > 1:
            p = [[sum([p[i][m] * a[m][j] for m in rn]) for j in rn] for i in rn]
        e_k, i_k = ce[k], ci[k]
        for i in rn:
            ei, ii, pi = exp[i], integ[i], p[i]
            for j in rn:
                ei[j] += e_k * pi[j]
                ii[j] += i_k * pi[j]
    e_nu = math.exp(an) * (1.0 + 1e-12)
    rad_e = tail + _REL * e_nu
    rad_i = r * tail + _REL * r * e_nu
    rt = r * tail
    cs = (_poly(coef.corr_state_nu, nu) + tail) * _INFL + 1e-300
    cin = (_poly(coef.corr_input_nu, nu) + rt) * _INFL + 1e-300
    ihi = (_poly(coef.input_higher_nu, nu) + rt) * _INFL + 1e-300
    c1, h1 = coef.corr_input_first * _INFL, coef.input_higher_first * _INFL
    return TaylorEnclosure(
        exp=np.array(exp),
        exp_list=exp,
        exp_abs=[[abs(v) for v in row] for row in exp],
        exp_rad=[[rad_e] * n for _ in rn],
        integral=integ,
        integral_abs=[[abs(v) for v in row] for row in integ],
        integral_rad=[[rad_i] * n for _ in rn],
        corr_state=[[cs] * n for _ in rn],
        corr_input=[[c1 * v + cin for v in row] for row in abs_a],
        input_higher=[[h1 * v + ihi for v in row] for row in abs_a],
    )
