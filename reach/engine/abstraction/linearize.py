"""Local linear model of the controller over a cell's region γ (paper step "linearize").

Per cell, as in the paper's ``sim_cell.py``:

1. γ (``gamma_box``): the box hull of the cell and of the simulated end points, widened on each
   side by ``bloat`` × its width in that state.
2. Least squares φ ≈ a·s + b over ``n_regression`` samples of γ × latent box (the 2^d corners of
   γ included, latents uniform), the network evaluated batched.
3. U (``residual_bounds``): [min, max] of the residuals φ − (a·s + b), each end pushed *away from
   zero* by the factor ``residual_scale`` (1.1): lo' = lo − 0.1·|lo|, hi' = hi + 0.1·|hi|.
   Least squares with an intercept has residuals of mean 0, so lo ≤ 0 ≤ hi and this is exactly
   the paper's [1.1·lo, 1.1·hi]; written this way, an interval that does not contain 0 still only
   grows (a plain ×1.1 of [0.5, 1] would give [0.55, 1.1], which drops [0.5, 0.55)).

A network with m outputs gets one fit per output over the same samples: one design matrix, m
right-hand sides (``fit_linear``), U per output; one γ for all of them.

Soundness: U is a *sampled* bound, not a proof; the model φ ∈ a·s + b + U over γ × latents is
what the verifier (``verified_U``) checks. The reach engine's result is sound for the
abstract loop (linear model + any time-varying u in U) as long as every set stays in γ.

Glossary: γ -> ``gamma``, bf -> ``bloat``, U -> ``residual_bounds``, a -> ``slope``,
b -> ``intercept``.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable

import numpy as np

from reach.engine.abstraction.samples import start_states
from reach.systems.closed_loop import NetworkContract

__all__ = ["LinearFit", "RegressionSamples", "gamma_box", "residual_bounds", "raw_range",
           "fit_linear", "linearize_batch"]


@dataclass(frozen=True)
class LinearFit:
    """φ ≈ slope·s + intercept + u, u ∈ residual_bounds, fitted over ``gamma`` (d, 2).

    One output: slope (d,), intercept float, the bounds pairs; m outputs: slope (m, d),
    intercept (m,), the bounds m pairs (the forms of ``LinearControllerModel``)."""

    gamma: np.ndarray
    slope: np.ndarray
    intercept: float | np.ndarray
    residual_bounds: tuple[float, float] | tuple[tuple[float, float], ...]
    raw_residuals: tuple[float, float] | tuple[tuple[float, float], ...]


def gamma_box(cell_box: np.ndarray, end_points: np.ndarray, bloat: float) -> np.ndarray:
    """Hull of the cell box (d, 2) and end points (N, d), widened by bloat × width per side."""
    cell_box = np.asarray(cell_box, dtype=float)
    lo = np.minimum(cell_box[:, 0], end_points.min(axis=0))
    hi = np.maximum(cell_box[:, 1], end_points.max(axis=0))
    pad = bloat * (hi - lo)
    return np.stack([lo - pad, hi + pad], axis=1)


def residual_bounds(residuals: np.ndarray, scale: float
                    ) -> tuple[float, float] | tuple[tuple[float, float], ...]:
    """[min, max] of the residuals with each end moved away from 0 by the factor ``scale``;
    residuals (N, m): one such pair per output."""
    if np.ndim(residuals) == 2:
        return tuple(residual_bounds(residuals[:, j], scale) for j in range(residuals.shape[1]))
    lo, hi = float(np.min(residuals)), float(np.max(residuals))
    grow = scale - 1.0
    return lo - grow * abs(lo), hi + grow * abs(hi)


def raw_range(residuals: np.ndarray) -> tuple[float, float] | tuple[tuple[float, float], ...]:
    """(min, max) of the residuals; per output for residuals (N, m)."""
    if np.ndim(residuals) == 2:
        return tuple(raw_range(residuals[:, j]) for j in range(residuals.shape[1]))
    return float(residuals.min()), float(residuals.max())


def fit_linear(states: np.ndarray, phi: np.ndarray
               ) -> tuple[np.ndarray, float | np.ndarray, np.ndarray]:
    """Least squares phi ≈ slope·s + intercept; returns (slope, intercept, residuals).

    phi (N,): slope (d,), a float intercept; phi (N, m): the same design matrix with m
    right-hand sides, slope (m, d), intercept (m,), residuals (N, m)."""
    center = states.mean(axis=0)
    scale = np.maximum(states.std(axis=0), 1e-300)
    design = np.concatenate([np.ones((len(states), 1)), (states - center) / scale], axis=1)
    coef, *_ = np.linalg.lstsq(design, phi, rcond=None)
    if np.ndim(phi) == 2:
        slope = (coef[1:] / scale[:, None]).T
        intercept = coef[0] - slope @ center
        return slope, intercept, phi - (states @ slope.T + intercept)
    slope = coef[1:] / scale
    intercept = float(coef[0] - slope @ center)
    residuals = phi - (states @ slope + intercept)
    return slope, intercept, residuals


@dataclass(frozen=True)
class RegressionSamples:
    """The samples of one fit: states (N, d) in γ, latents (N, n_z), network values (N,) or
    (N, m)."""

    gamma: np.ndarray
    states: np.ndarray
    latents: np.ndarray
    phi: np.ndarray
    n_corners: int
    n_new: int          # rows the network evaluated for this fit (the rest were reused)


def _volume(box: np.ndarray) -> float:
    return float(np.prod(box[:, 1] - box[:, 0]))


def _draw(gamma: np.ndarray, n: int, contract: NetworkContract, rng: np.random.Generator,
          previous: RegressionSamples | None) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """New rows (states, latents) to evaluate and the reused rows' indices into ``previous``.

    Without ``previous``: γ's corners + uniform points of γ. With a previous sample set over
    γ₀ ⊆ γ: a uniform point of γ lies in γ₀ with probability p = vol γ₀ / vol γ and is then
    uniform in γ₀, else uniform in γ − γ₀. So we keep Binomial(N, p) of the previous iid points
    and draw the rest uniformly in γ − γ₀ (rejection from γ): the same distribution as a fresh
    draw, at a fraction 1 − p of the network calls.
    """
    lo, hi = np.asarray(contract.latent_low), np.asarray(contract.latent_high)
    corners = start_states(gamma, min(n, 2 ** gamma.shape[0]), rng)
    n_rand = n - len(corners)
    keep = None
    if previous is None:
        fresh = rng.uniform(gamma[:, 0], gamma[:, 1], size=(n_rand, gamma.shape[0]))
    else:
        g0 = previous.gamma
        m = int(rng.binomial(n_rand, min(1.0, _volume(g0) / _volume(gamma))))
        m = min(m, len(previous.states) - previous.n_corners)
        keep = np.arange(previous.n_corners, previous.n_corners + m)
        parts, need = [], n_rand - m
        while need > 0:
            cand = rng.uniform(gamma[:, 0], gamma[:, 1], size=(2 * need + 16, gamma.shape[0]))
            outside = np.any((cand < g0[:, 0]) | (cand > g0[:, 1]), axis=1)
            parts.append(cand[outside][:need])
            need -= len(parts[-1])
        fresh = np.concatenate(parts) if parts else np.empty((0, gamma.shape[0]))
    states = np.concatenate([corners, fresh])
    latents = rng.uniform(lo, hi, size=(len(states), len(lo)))
    return states, latents, keep


# Sequential regression (``stop_tol`` > 0): rows per round, as a fraction of ``n_samples``, and
# the rounds every cell takes before its fit may stop (so at least 2/8 of the samples).
ROUND_FRACTION = 8
MIN_ROUNDS = 2


def _model_drift(corners: np.ndarray, a0: np.ndarray, b0, a1: np.ndarray, b1) -> np.ndarray:
    """max over γ's corners (2^d, d) of |(a1 - a0)·s + (b1 - b0)|, per output ((m,), or (1,)
    for one output): a difference of two linear models is largest at a corner."""
    da = np.atleast_2d(np.asarray(a1, dtype=float) - np.asarray(a0, dtype=float))   # (m, d)
    db = np.atleast_1d(np.asarray(b1, dtype=float) - np.asarray(b0, dtype=float))   # (m,)
    return np.abs(corners @ da.T + db).max(axis=0)


def _stable(gamma: np.ndarray, before: tuple, after: tuple, tol: float) -> bool:
    """Whether the fit moved by at most ``tol`` × its residual width between two rounds: both
    ends of the raw residual range and the model a·s + b anywhere on γ (per output)."""
    (a0, b0, r0), (a1, b1, r1) = before, after
    lo0, hi0 = np.atleast_2d(r0).T if np.ndim(r0) == 1 else np.asarray(r0).T
    lo1, hi1 = np.atleast_2d(r1).T if np.ndim(r1) == 1 else np.asarray(r1).T
    # an exactly linear network has a residual width of round-off only: a floor relative to
    # the model's size lets its fit stop too
    corners = np.array(list(itertools.product(*np.asarray(gamma, dtype=float))))
    size = np.abs(corners @ np.atleast_2d(a1).T + np.atleast_1d(b1)).max(axis=0)
    width = np.maximum(hi1 - lo1, 1e-9 * np.maximum(size, 1.0))
    moved = np.maximum(np.maximum(np.abs(lo1 - lo0), np.abs(hi1 - hi0)),
                       _model_drift(corners, a0, b0, a1, b1))
    return bool(np.all(moved <= tol * width))


def _sequential_phi(contract: NetworkContract, network: Callable[[np.ndarray], np.ndarray],
                    gammas: np.ndarray, draws: list, tol: float) -> list[np.ndarray]:
    """The network on a prefix of each cell's drawn rows, in rounds of 1/ROUND_FRACTION of
    them (every cell of the batch in one network call a round): a cell stops after round r >=
    MIN_ROUNDS once its least-squares fit over the prefix moved by at most ``tol`` × its
    residual width since round r - 1 (:func:`_stable`), else it runs to all rows.

    Why a prefix: the rows were drawn i.i.d. (the corners first), so any prefix is a sample of
    the same distribution, and with no early stop the rows, the network values and the fit are
    exactly those of the one-call path. Nothing here is a soundness step (module docstring):
    fewer rows give a U that is sampled from fewer points; the proof of U is the verifier's."""
    n_rows = [len(d[0]) for d in draws]
    step = max(1, -(-max(n_rows) // ROUND_FRACTION))
    phis: list[list[np.ndarray]] = [[] for _ in draws]
    last: list[tuple | None] = [None] * len(draws)
    active = list(range(len(draws)))          # every cell has rows (n_samples >= 8)
    at, rnd = 0, 0
    while active:
        rnd += 1
        ends = {c: min(at + step, n_rows[c]) for c in active}
        x = contract.network_input(np.concatenate([draws[c][0][at:ends[c]] for c in active]),
                                   np.concatenate([draws[c][1][at:ends[c]] for c in active]))
        phi = network(x)
        off, still = 0, []
        for c in active:
            k = ends[c] - at
            phis[c].append(phi[off:off + k])
            off += k
            if ends[c] >= n_rows[c]:
                continue                        # every row evaluated
            slope, intercept, res = fit_linear(draws[c][0][:ends[c]], np.concatenate(phis[c]))
            now = (slope, intercept, raw_range(res))
            if rnd >= MIN_ROUNDS and last[c] is not None and _stable(gammas[c], last[c], now,
                                                                     tol):
                continue                        # stable: stop at this prefix
            last[c] = now
            still.append(c)
        active, at = still, at + step
    return [np.concatenate(p) for p in phis]


def linearize_batch(contract: NetworkContract, network: Callable[[np.ndarray], np.ndarray],
                    gammas: np.ndarray, n_samples: int, residual_scale: float,
                    rngs: list[np.random.Generator],
                    previous: list[RegressionSamples | None] | None = None,
                    stop_tol: float = 0.0
                    ) -> tuple[list[LinearFit], list[RegressionSamples]]:
    """One :class:`LinearFit` per γ in ``gammas`` (C, d, 2); one network call for all cells.

    ``previous[c]`` (the samples of a smaller γ of the same cell) lets a retry reuse the points
    that fall in the old γ (see ``_draw``); the fit is always a fresh least squares over
    as many points distributed uniformly over the new γ (its corners included) as the first
    fit of the cell had. ``stop_tol`` > 0: a cell's first fit takes its rows in rounds and
    stops once the fit is stable (:func:`_sequential_phi`); 0 evaluates all ``n_samples``
    rows of every cell at once (the paper's sampling)."""
    previous = previous or [None] * len(gammas)
    targets = [n_samples if p is None else len(p.states) for p in previous]
    draws = [_draw(np.asarray(g, dtype=float), n, contract, r, p)
             for g, n, r, p in zip(gammas, targets, rngs, previous)]
    first = [c for c, p in enumerate(previous) if p is None]
    if stop_tol > 0 and first:
        seq = dict(zip(first, _sequential_phi(contract, network,
                                              np.asarray(gammas, dtype=float)[first],
                                              [draws[c] for c in first], stop_tol)))
        draws = [(st[:len(seq[c])], la[:len(seq[c])], keep) if c in seq else (st, la, keep)
                 for c, (st, la, keep) in enumerate(draws)]
        targets = [len(seq[c]) if c in seq else n for c, n in enumerate(targets)]
        rest = [c for c in range(len(draws)) if c not in seq]
    else:
        seq, rest = {}, list(range(len(draws)))
    phis = dict(seq)
    if rest:
        new_phi = network(contract.network_input(np.concatenate([draws[c][0] for c in rest]),
                                                 np.concatenate([draws[c][1] for c in rest])))
        at = 0
        for c in rest:
            phis[c] = new_phi[at:at + len(draws[c][0])]
            at += len(draws[c][0])
    fits, samples = [], []
    for c, (g, (st, la, keep), prev) in enumerate(zip(gammas, draws, previous)):
        n_new = len(st)
        phi = phis[c]
        n_corners = min(targets[c], 2 ** st.shape[1])      # _draw's corners come first
        if keep is not None and len(keep):
            st = np.concatenate([st[:n_corners], prev.states[keep], st[n_corners:]])
            la = np.concatenate([la[:n_corners], prev.latents[keep], la[n_corners:]])
            phi = np.concatenate([phi[:n_corners], prev.phi[keep], phi[n_corners:]])
        slope, intercept, res = fit_linear(st, phi)
        gb = np.asarray(g, dtype=float)
        fits.append(LinearFit(gamma=gb, slope=slope, intercept=intercept,
                              residual_bounds=residual_bounds(res, residual_scale),
                              raw_residuals=raw_range(res)))
        samples.append(RegressionSamples(gb, st, la, phi, n_corners, n_new))
    return fits, samples
