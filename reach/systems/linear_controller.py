"""The per-cell local linear model of the network controller: φ = a·s + b + u, u ∈ U.

Paper step "linearize": the least-squares fit over γ × latents gives slope a and intercept b; U
is the residual range (widened). The reach engine treats u as an arbitrary measurable signal
with values in U, so the model covers the network on γ whenever U bounds the residual there
(which the verifier proves).

Glossary: slope = a (physical units: deg/m, deg/deg for TaxiNet), intercept = b [deg],
residual_bounds = U = [u_lo, u_hi] [deg].
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["LinearControllerModel"]


@dataclass(frozen=True, eq=False)
class LinearControllerModel:
    """φ = slope·x + intercept + u with u(t) ∈ residual_bounds."""

    slope: np.ndarray
    intercept: float
    residual_bounds: tuple[float, float]

    def __post_init__(self) -> None:
        a = np.array(self.slope, dtype=float).reshape(-1)
        if a.size == 0 or not np.all(np.isfinite(a)):
            raise ValueError(f"LinearControllerModel: slope must be a finite non-empty vector, "
                             f"got {self.slope!r}")
        a.setflags(write=False)
        b = float(self.intercept)
        lo, hi = (float(v) for v in self.residual_bounds)
        if not (np.isfinite(b) and np.isfinite(lo) and np.isfinite(hi)):
            raise ValueError("LinearControllerModel: intercept and residual_bounds must be finite, "
                             f"got {self.intercept!r}, {self.residual_bounds!r}")
        if lo > hi:
            raise ValueError(f"LinearControllerModel: residual_bounds must have lo <= hi, "
                             f"got [{lo}, {hi}]")
        object.__setattr__(self, "slope", a)
        object.__setattr__(self, "intercept", b)
        object.__setattr__(self, "residual_bounds", (lo, hi))

    @property
    def n_states(self) -> int:
        """Length of the slope vector."""
        return int(self.slope.shape[0])

    def control(self, x: np.ndarray, u: np.ndarray | float = 0.0) -> np.ndarray:
        """φ for states x (N, n) and residuals u (N,) or scalar."""
        return np.asarray(x, dtype=float) @ self.slope + self.intercept + np.asarray(u, dtype=float)

    @classmethod
    def held(cls, n_states: int, phi_lo: float, phi_hi: float) -> LinearControllerModel:
        """A control held in [phi_lo, phi_hi] (the fixed-frequency baseline): slope 0."""
        mid = 0.5 * (phi_lo + phi_hi)
        # U must contain [lo - mid, hi - mid] exactly; round its ends outward.
        return cls(np.zeros(n_states), mid, (float(np.nextafter(phi_lo - mid, -np.inf)),
                                             float(np.nextafter(phi_hi - mid, np.inf))))
