"""Linear relaxation of Sigmoid and Tanh on an interval: two parallel lines.

For f = sigmoid or tanh on [l, u] we take the chord slope k = (f(u) - f(l)) / (u - l) (f'(c) at
the centre when the interval is narrower than 1e-9) and the intercepts

    b_lo = min over z in [l, u] of f(z) - k z,     b_up = max over z in [l, u] of f(z) - k z,

so that k z + b_lo <= f(z) <= k z + b_up on the whole interval. Why the min / max are exact:
g(z) = f(z) - k z is smooth, so its extrema on [l, u] lie at l, u or where f'(z) = k, and those
points have a closed form (sigmoid: f' = s (1 - s) = k gives s = (1 +- sqrt(1 - 4k)) / 2, z =
log(s / (1 - s)); tanh: f' = 1 - t^2 = k gives t = +-sqrt(1 - k), z = atanh(t)). A computed
stationary point off by dz changes g by O(dz^2) (g' = 0 there), far below the outward pad of
1e-10 (1 + |g|) that each intercept gets. Any slope k gives valid lines this way; the chord is
the choice auto_LiRPA-style relaxations use on intervals that straddle the inflection point,
and it keeps both lines tight at the ends. Sound for any l <= u (the tests sample densely
inside the lines and plant a bug).
"""
from __future__ import annotations

import numpy as np

__all__ = ["activation", "derivative", "relaxation", "max_derivative"]

_PAD = 1e-10


def activation(kind: str, z: np.ndarray) -> np.ndarray:
    """sigmoid or tanh in float64."""
    if kind == "tanh":
        return np.tanh(z)
    return 0.5 * (1.0 + np.tanh(0.5 * z))


def derivative(kind: str, z: np.ndarray) -> np.ndarray:
    """f'(z)."""
    y = activation(kind, z)
    return 1.0 - y * y if kind == "tanh" else y * (1.0 - y)


def max_derivative(kind: str, l: np.ndarray, u: np.ndarray) -> np.ndarray:
    """max of f' over [l, u]: f' is even and decreasing in |z|, so at the point nearest 0."""
    return derivative(kind, np.clip(0.0, l, u))


def _stationary(kind: str, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two points where f'(z) = k (NaN where there are none)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        if kind == "tanh":
            t = np.sqrt(1.0 - k)
            z = np.arctanh(np.where(t < 1.0, t, np.nan))
        else:
            d = np.sqrt(1.0 - 4.0 * k)
            s = 0.5 * (1.0 + d)
            z = np.log(s / (1.0 - s))
            z = np.where(np.isfinite(z), z, np.nan)
    return z, -z


def relaxation(kind: str, l: np.ndarray, u: np.ndarray):
    """(k, b_lo, b_up) elementwise with k z + b_lo <= f(z) <= k z + b_up on [l, u]."""
    l, u = np.asarray(l, dtype=np.float64), np.asarray(u, dtype=np.float64)
    fl, fu = activation(kind, l), activation(kind, u)
    wide = (u - l) > 1e-9
    k = np.where(wide, (fu - fl) / np.where(wide, u - l, 1.0),
                 derivative(kind, 0.5 * (l + u)))
    k = np.clip(k, 0.0, None)
    cands = [l, u]
    for z in _stationary(kind, k):
        cands.append(np.where(np.isfinite(z) & (z > l) & (z < u), z, l))
    g = np.stack([activation(kind, z) - k * z for z in cands])
    lo, hi = g.min(axis=0), g.max(axis=0)
    return k, lo - _PAD * (1.0 + np.abs(lo)), hi + _PAD * (1.0 + np.abs(hi))
