"""The start states of a cell box: its corners first, then uniform random points.

One rule for every step that samples a box (the network simulations, the abstract loop's
simulations for γ growth, the corners of the fit's γ); numpy only, so those steps share it
without importing each other.
"""
from __future__ import annotations

import itertools

import numpy as np

__all__ = ["start_states"]


def start_states(box: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """n points of ``box`` (d, 2): its 2^d corners first (as many as fit), then uniform."""
    box = np.asarray(box, dtype=float)
    corners = np.array(list(itertools.product(*box)), dtype=float)[:n]
    rand = rng.uniform(box[:, 0], box[:, 1], size=(n - len(corners), box.shape[0]))
    return np.concatenate([corners, rand], axis=0)
