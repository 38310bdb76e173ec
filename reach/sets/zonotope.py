"""Zonotopes Z = {c + G·β : β ∈ [-1, 1]^m} in float64, with outward-rounded box hulls.

The set representation of the reach engine (Althoff et al. 2008, sec. III; Girard 2005). Paper
step: the one-step reach sets of the closed loop, zonotope order 50 (CORA's default).

Why sound:
- ``box`` (interval hull) computes c ± Σ|g|; the float sum of m non-negative terms has relative
  error at most (m-1)·u (u = 2^-53, Higham, Accuracy and Stability, thm 4.3). The radius is scaled
  by (1 + (m+2)·2^-52) and the ends rounded one ulp outward, so the box contains Z.
- ``reduce_girard`` (Girard 2005, sec. 4; CORA ``priv_reduceGirard``) replaces the generators
  of smallest ‖g‖₁ - ‖g‖∞ by the axis box of their sum of absolute values; the Minkowski sum
  of segments lies in that box for any choice of generators, so the result contains Z. The
  absolute sums are rounded up the same way as in ``box``.
- ``linear_map`` and ``minkowski_sum`` are exact in real arithmetic; their float rounding is NOT
  covered here. Callers that need enclosures (the reach engine) add a rounding box themselves
  (see ``reach.engine.reach_step.reachability``); :func:`rounding_box_of_map` gives one.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Zonotope", "rounding_box_of_map", "box_radius", "girard_reduce"]

_U = 2.0 ** -53


def box_radius(generators: np.ndarray) -> np.ndarray:
    """Upper bound of Σ_j |G_ij| per row (outward rounded)."""
    m = generators.shape[1]
    s = np.abs(generators).sum(axis=1)
    return np.nextafter(s * (1.0 + (m + 2) * 2.0 * _U), np.inf)


def rounding_box_of_map(matrix: np.ndarray, center: np.ndarray, generators: np.ndarray
                        ) -> np.ndarray:
    """Radius of a box covering the float error of computing (M c, M G) (Higham thm 3.5)."""
    k = matrix.shape[1]
    gamma = 2.0 * (k + 1) * _U
    mag = np.abs(matrix) @ (np.abs(center) + np.abs(generators).sum(axis=1))
    return np.nextafter(gamma * mag * (1.0 + 1e-10), np.inf) + 1e-300


def girard_reduce(generators: np.ndarray, max_generators: int) -> np.ndarray:
    """Girard's reduction to at most ``max_generators`` (≥ n) generators (sound enclosure)."""
    n, m = generators.shape
    if m <= max_generators:
        return generators
    absg = np.abs(generators)
    score = absg.sum(axis=0) - absg.max(axis=0)
    n_keep = max_generators - n
    if n_keep > 0:
        idx = np.argpartition(score, m - n_keep)
        small, keep = idx[: m - n_keep], idx[m - n_keep:]
    else:
        small, keep = np.arange(m), np.arange(0)
    rad = box_radius(generators[:, small])
    return np.concatenate([generators[:, keep], np.diag(rad)], axis=1)


@dataclass(frozen=True, eq=False)
class Zonotope:
    """Center (n,) and generator matrix (n, m)."""

    center: np.ndarray
    generators: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=float).reshape(-1)
        g = np.asarray(self.generators, dtype=float)
        if g.ndim != 2 or g.shape[0] != c.shape[0]:
            raise ValueError(f"Zonotope: generators shape {g.shape} does not fit center "
                             f"of length {c.shape[0]}")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(g))):
            raise ValueError("Zonotope: non-finite center or generators")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "generators", g)

    @classmethod
    def from_box(cls, box: np.ndarray) -> Zonotope:
        """A zonotope containing the box (n, 2) (radius rounded up so no end is lost)."""
        box = np.asarray(box, dtype=float)
        lo, hi = box[:, 0], box[:, 1]
        if np.any(lo > hi):
            raise ValueError(f"Zonotope.from_box: lo > hi in {box.tolist()}")
        c = 0.5 * (lo + hi)
        rad = np.nextafter(np.maximum(np.nextafter(hi - c, np.inf),
                                      np.nextafter(c - lo, np.inf)), np.inf)
        return cls(c, np.diag(rad))

    @property
    def dim(self) -> int:
        """State dimension n."""
        return self.center.shape[0]

    @property
    def n_generators(self) -> int:
        """Number of generators m."""
        return self.generators.shape[1]

    @property
    def order(self) -> float:
        """m / n."""
        return self.n_generators / self.dim

    def box(self) -> np.ndarray:
        """Outward-rounded interval hull, (n, 2)."""
        rad = box_radius(self.generators)
        return np.stack([np.nextafter(self.center - rad, -np.inf),
                         np.nextafter(self.center + rad, np.inf)], axis=1)

    def support_bounds(self, direction: np.ndarray) -> tuple[float, float]:
        """Outward bounds of min and max of d·z over Z."""
        d = np.asarray(direction, dtype=float)
        dc = float(d @ self.center)
        dg = np.abs(d @ self.generators)
        m = dg.shape[0] + self.dim
        r = float(np.nextafter(dg.sum() * (1.0 + (m + 2) * 2.0 * _U), np.inf))
        err = 2.0 * (self.dim + 1) * _U * float(np.abs(d) @ np.abs(self.center))
        return (float(np.nextafter(dc - r - err, -np.inf)),
                float(np.nextafter(dc + r + err, np.inf)))

    def linear_map(self, matrix: np.ndarray) -> Zonotope:
        """M·Z (exact in real arithmetic; float rounding not enclosed)."""
        m = np.asarray(matrix, dtype=float)
        return Zonotope(m @ self.center, m @ self.generators)

    def translate(self, v: np.ndarray) -> Zonotope:
        """Z + v."""
        return Zonotope(self.center + np.asarray(v, dtype=float), self.generators)

    def minkowski_sum(self, other: Zonotope) -> Zonotope:
        """Z ⊕ other (concatenated generators)."""
        return Zonotope(self.center + other.center,
                        np.concatenate([self.generators, other.generators], axis=1))

    def reduce(self, order: int) -> Zonotope:
        """Girard-reduced enclosure with at most ``order``·n generators."""
        if order < 1:
            raise ValueError(f"Zonotope.reduce: order must be >= 1, got {order}")
        return Zonotope(self.center, girard_reduce(self.generators, order * self.dim))

    def meets_boxes(self, boxes: np.ndarray) -> np.ndarray:
        """Per closed box (N, n, 2): False only where the box provably misses Z.

        Z and a box are disjoint when some direction d separates them: max of d·z over Z below
        min of d·x over the box, or the other way round. Any d gives a valid proof, so the
        directions only decide how many misses are found: the axes (the box test) and, in 2-D,
        the normals of Z's generators. Two convex polygons that do not meet are separated by a
        normal of an edge of one of them (the separating-axis theorem), and Z's edges are
        parallel to its generators, the box's to the axes: in 2-D the test is exact. In other
        dimensions only the axes are used (the box test, conservative).

        Rounding: both supports are computed in float64 with at most n + m + 2 operations per
        direction, each of relative error 2^-53, so their errors are below (n + m + 2)·2^-53
        (< 5e-13 for m <= 4000) times the magnitudes |d|·(|c| + Σ|g|) and |d|·(|lo| + |hi|);
        a box is called missed only when the gap exceeds 1e-12 of those magnitudes plus
        1e-300, so a box that meets Z is never called missed. The same slack covers the float
        rounding of the cell boxes themselves (a few ulps of |lo|, |hi|).
        """
        b = np.asarray(boxes, dtype=float)
        if b.ndim != 3 or b.shape[1:] != (self.dim, 2):
            raise ValueError(f"Zonotope.meets_boxes: boxes must be (N, {self.dim}, 2), "
                             f"got {b.shape}")
        g = self.generators[:, np.any(self.generators != 0, axis=0)]
        dirs = [np.eye(self.dim)]
        if self.dim == 2 and g.shape[1]:
            dirs.append(np.stack([-g[1], g[0]], axis=1))
        d = np.concatenate(dirs)                                   # (D, n)
        z_mid = d @ self.center                                    # (D,)
        z_rad = np.abs(d @ g).sum(axis=1) if g.shape[1] else np.zeros(len(d))
        # magnitudes without cancellation: they bound every rounding error of the sums
        z_mag = np.abs(d) @ (np.abs(self.center) + np.abs(g).sum(axis=1))
        b_mid = 0.5 * (b[:, :, 0] + b[:, :, 1]) @ d.T              # (N, D)
        b_half = 0.5 * (b[:, :, 1] - b[:, :, 0]) @ np.abs(d).T
        b_mag = (0.5 * (np.abs(b[:, :, 0]) + np.abs(b[:, :, 1]))) @ np.abs(d).T + b_half
        slack = 1e-12 * (z_mag[None, :] + b_mag) + 1e-300
        gap = np.abs(b_mid - z_mid[None, :]) - (z_rad[None, :] + b_half)
        return ~np.any(gap > slack, axis=1)

    def contained_in_box(self, box: np.ndarray) -> bool:
        """True if the (outward) interval hull lies in the closed box (n, 2)."""
        b = self.box()
        box = np.asarray(box, dtype=float)
        return bool(np.all(b[:, 0] >= box[:, 0]) and np.all(b[:, 1] <= box[:, 1]))

    def contains_points_box(self, points: np.ndarray) -> np.ndarray:
        """Per point (N, n): inside the interval hull (a necessary test of membership)."""
        b = self.box()
        p = np.asarray(points, dtype=float)
        return np.all((p >= b[:, 0]) & (p <= b[:, 1]), axis=1)
