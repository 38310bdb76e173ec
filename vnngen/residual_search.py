"""Where a cell model's residual NN(x) - (a.s + b) is largest and smallest on a region.

The tiered benchmark (:mod:`vnngen.tiers`) sets each instance's U from these estimates: an
unsat candidate's U lies a margin outside the best values found (and is then proved by the
checker), a sat candidate's U side just inside the best value found at an *interior* point
(and the point is replayed with onnxruntime). Nothing here is a proof: the search only finds
points, and every point it reports is evaluated, never inferred.

The controller is read as :func:`vnngen._portable.affine_chain` gives it (affine and ReLU
layers over the network input x = [latents, state / scale]); values are computed in float64 on
the file's float32 weights. The search: uniform samples and every corner of the box, then
projected sign-gradient ascent (and descent) from the best samples, with the exact gradient of
the piecewise-linear network (its ReLU pattern at the point).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

__all__ = ["ResidualModel", "Extremes", "residual", "search", "corners"]


@dataclass(frozen=True)
class ResidualModel:
    """r(x) = NN(x) - (a.s + b), s = x[n_z:] * scale, on network inputs x (rows)."""

    layers: tuple                       # vnngen._portable.affine_chain of the controller
    slope: np.ndarray                   # a, per state (output unit per state unit)
    intercept: float                    # b
    scale: np.ndarray                   # state = network input * scale
    n_latent: int

    @property
    def w(self) -> np.ndarray:
        """The slope over the whole network input (0 on the latents)."""
        return np.concatenate([np.zeros(self.n_latent), self.slope * self.scale])


def residual(model: ResidualModel, x: np.ndarray) -> np.ndarray:
    """r at each row of ``x`` (float64)."""
    h = np.asarray(x, dtype=np.float64).T
    for la in model.layers:
        if la[0] == "relu":
            h = np.maximum(h, 0.0)
        else:
            h = la[1].astype(np.float64) @ h + la[2].astype(np.float64)[:, None]
    return h[0] - np.asarray(x, dtype=np.float64) @ model.w - model.intercept


def _gradient(model: ResidualModel, x: np.ndarray) -> np.ndarray:
    """dr/dx at each row of ``x`` (the ReLU pattern at the point)."""
    h = np.asarray(x, dtype=np.float64).T
    masks = []
    for la in model.layers:
        if la[0] == "relu":
            masks.append(h > 0)
            h = np.maximum(h, 0.0)
        else:
            masks.append(None)
            h = la[1].astype(np.float64) @ h + la[2].astype(np.float64)[:, None]
    g = np.zeros((h.shape[0], h.shape[1]))
    g[0] = 1.0
    for la, mask in zip(reversed(model.layers), reversed(masks)):
        g = g * mask if la[0] == "relu" else la[1].astype(np.float64).T @ g
    return g.T - model.w[None, :]


def corners(box: np.ndarray) -> np.ndarray:
    """Every corner of ``box`` (rows lo, hi), one per row."""
    return np.array(list(itertools.product(*[(lo, hi) for lo, hi in box])), dtype=np.float64)


@dataclass(frozen=True)
class Extremes:
    """The best points found: value and input of the maximum and the minimum, the largest and
    smallest value at a corner, and among the uniform samples (which include the corners)."""

    max_value: float
    max_x: np.ndarray
    min_value: float
    min_x: np.ndarray
    corner_max: float
    corner_min: float
    sample_max: float
    sample_min: float


def _ascend(model: ResidualModel, x: np.ndarray, box: np.ndarray, sign: float,
            steps: int) -> np.ndarray:
    """Projected sign-gradient steps on sign * r from the rows of ``x``, step size halving
    from a quarter of each width; returns the final points."""
    width = box[:, 1] - box[:, 0]
    x = x.copy()
    best, best_v = x.copy(), sign * residual(model, x)
    for t in range(steps):
        step = width * 0.25 * (0.5 ** (4.0 * t / steps))
        x = np.clip(x + sign * step * np.sign(_gradient(model, x)), box[:, 0], box[:, 1])
        v = sign * residual(model, x)
        better = v > best_v
        best[better], best_v[better] = x[better], v[better]
    return best


def search(model: ResidualModel, box: np.ndarray, *, samples: int = 20000, starts: int = 64,
           steps: int = 200, seed: int = 0) -> Extremes:
    """Extremes of r on ``box`` (rows lo, hi in network units): ``samples`` uniform points and
    the corners, then ``steps`` of projected ascent and descent from the ``starts`` best."""
    box = np.asarray(box, dtype=np.float64)
    rng = np.random.default_rng(seed)
    cor = corners(box)
    pts = np.vstack([cor, box[:, 0] + rng.random((samples, len(box))) * (box[:, 1] - box[:, 0])])
    v = residual(model, pts)
    vc = v[:len(cor)]
    out = {}
    for sign, name in ((1.0, "max"), (-1.0, "min")):
        order = np.argsort(-sign * v)[:starts]
        ends = _ascend(model, pts[order], box, sign, steps)
        ev = residual(model, ends)
        k = int(np.argmax(sign * ev))
        if sign * ev[k] >= sign * v[order[0]]:
            out[name] = (float(ev[k]), ends[k])
        else:
            out[name] = (float(v[order[0]]), pts[order[0]])
    return Extremes(out["max"][0], out["max"][1], out["min"][0], out["min"][1],
                    float(vc.max()), float(vc.min()), float(v.max()), float(v.min()))
