"""The plant's interface: the vector field ẋ = f(x, φ) and, for the reach engine, its derivatives.

Protocols only (numpy, no other module of reach): the engine's reach step integrates a plant and
needs nothing else of a system's description (its grid, properties, network contract), so it
imports this module, not ``reach.systems.closed_loop``.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol

import numpy as np

__all__ = ["Plant", "DifferentiablePlant", "BatchDifferentiablePlant"]


class Plant(Protocol):
    """The plant ẋ = f(x, φ) with x the states and φ the network's (scalar) output."""

    def f(self, x: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """Vector field, batched: x (N, n), φ (N,) -> (N, n)."""
        ...


class DifferentiablePlant(Plant, Protocol):
    """A plant with what the reach engine needs (CORA ``nonlinearSys``: function + derivatives).

    Derivatives are taken in w = (x, φ). ``hessian_bounds`` must be *sound*: every second
    derivative of f over the box lies in the returned interval (outward rounded), and it returns
    infinite bounds where f is undefined on the box. Point methods take and return Python floats:
    the reach engine calls them once per 0.01 s step, where numpy's per-call cost would dominate.
    """

    def value_and_jacobian(self, x: Sequence[float], phi: float
                           ) -> tuple[list[float], list[list[float]], list[float]]:
        """(f (n,), ∂f/∂x (n×n), ∂f/∂φ (n,)) at one point, as Python floats (round to nearest).

        Infinite values where f is undefined there.
        """
        ...

    def hessian_bounds(self, lo: Sequence[float], hi: Sequence[float]
                       ) -> list[tuple[int, int, int, float, float]]:
        """Sparse outward bounds (i, j, k, lo, hi), j ≤ k, of ∂²f_i/∂w_j∂w_k over the box
        [lo, hi] of w = (x, φ) (length n+1); unlisted entries are zero on the whole box."""
        ...



class BatchDifferentiablePlant(DifferentiablePlant, Protocol):
    """A plant that also gives its derivatives for B points at once (``reach_step_batch``)."""

    def value_and_jacobian_batch(self, x: np.ndarray, phi: np.ndarray
                                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x (B, n), φ (B,) -> f (B, n), ∂f/∂x (B, n, n), ∂f/∂φ (B, n); inf where undefined."""
        ...

    def hessian_bounds_batch(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Boxes (B, n+1) of w -> dense sound bounds (B, n, n+1, n+1, 2) of ∂²f_i/∂w_j∂w_k."""
        ...
