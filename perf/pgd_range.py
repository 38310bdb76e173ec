"""The largest range of a network over boxes that projected gradient ascent / descent finds.

A yardstick for sound bounds (``bench_control_bounds``, the tightness section): no sound
interval can be narrower than a range the network is seen to take, so ``sound width − PGD
width`` is an upper bound of how much looser than the truth the sound bounds are. Nothing
here is a claim: it is a (strong) search for inner points.

Per box and side: ``restarts`` starts (the box's centre, then uniform random points), then
``steps`` signed-gradient steps of a step size decaying geometrically from 1/4 to 1/1000 of
each dimension's width, each projected back onto the box; the best value of any iterate is
kept. float32 forward and backward on the chain (what float32 inference computes).
"""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["pgd_range"]


def _forward(network, x: torch.Tensor) -> torch.Tensor:
    """φ(x) (rows) on the network's affine/ReLU DAG, with autograd."""
    return network.torch_forward(x)[:, 0]


def pgd_range(network, boxes: np.ndarray, restarts: int = 64, steps: int = 60,
              seed: int = 0, chunk: int = 8192, linear: np.ndarray | None = None
              ) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of the network that PGD finds on each input box (N, n_in, 2); with
    ``linear`` (N, n_in), of the network minus ``linear[i] · x`` on box i (a residual)."""
    rng = np.random.default_rng(seed)
    boxes = np.asarray(boxes, dtype=float)
    n, d = boxes.shape[:2]
    lo, hi = boxes[:, :, 0], boxes[:, :, 1]
    starts = lo[:, None] + rng.random((n, restarts, d)) * (hi - lo)[:, None]
    starts[:, 0] = 0.5 * (lo + hi)
    out = []
    for sign in (-1.0, 1.0):
        best = np.full(n, -np.inf)
        x0 = starts.reshape(-1, d)
        own = np.repeat(np.arange(n), restarts)
        for s in range(0, x0.shape[0], chunk):
            sl = slice(s, s + chunk)
            b_lo = torch.tensor(lo[own[sl]], dtype=torch.float32)
            b_hi = torch.tensor(hi[own[sl]], dtype=torch.float32)
            width = b_hi - b_lo
            x = torch.tensor(x0[sl], dtype=torch.float32)
            lin = None if linear is None else torch.tensor(
                np.asarray(linear, dtype=float)[own[sl]], dtype=torch.float32)
            got = np.full(x.shape[0], -np.inf)
            for t in range(steps + 1):
                x.requires_grad_(True)
                y = _forward(network, x)
                if lin is not None:
                    y = y - (x * lin).sum(dim=1)
                y = sign * y
                got = np.maximum(got, y.detach().double().numpy())
                if t == steps:
                    break
                (g,) = torch.autograd.grad(y.sum(), x)
                eta = 0.25 * (0.004 ** (t / max(1, steps - 1)))
                with torch.no_grad():
                    x = torch.minimum(torch.maximum(x + eta * width * torch.sign(g), b_lo), b_hi)
            np.maximum.at(best, own[sl], got)
        out.append(sign * best)
    return out[0], out[1]
