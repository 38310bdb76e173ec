"""The Taylor enclosures of the linear part: e^{Ar}, ∫₀ʳ e^{As} ds and the time-interval
correction terms (Taylor + remainder), and their scalar weights per (r, η).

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

The weights (:class:`TaylorCoefficients`) are shared; both runs evaluate the bounds with them:
the one-cell run in Python floats (``conservative_linearization.taylor_enclosure``), the batched
run with a leading batch axis (``conservative_linearization_batch``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["TaylorCoefficients"]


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
