"""A sound U over γ from the per-cell sound control bounds, and the reach step that uses it.

The "∞ with verified U" column needs, per cell, a residual bound U with
``φ(x) − (a·s + b) ∈ U`` for every x in γ × latents. ``reach verify`` (``verified_step``) gets it
by asking the checker about the whole of γ, which is expensive: γ spans tens of cells in each
direction and CROWN is loose on such boxes. This module gets a sound U *without a new query*,
from the sound control bounds [φ_lo(c), φ_hi(c)] of every cell c (``control_bounds``, stored by
a ``reach run --hz F`` with ``--control-bounds sound``; they do not depend on F):

    γ ⊆ ∪ cells c touching γ, so for s ∈ box(c) ∩ γ and any latent z:
    φ(s, z) − a·s − b ∈ [φ_lo(c) − max_{box(c)∩γ} a·s − b,  φ_hi(c) − min_{box(c)∩γ} a·s − b]

and U is the hull of these intervals over the cells touching γ, widened outward by a pad that
covers the float64 rounding of these few operations (each below 1e-15 relative; the pad is
1e-9 deg + 1e-12 relative). The control bounds themselves hold for float32 inference and for
the exact network (their own margin). Nothing is claimed when γ leaves the grid (no bounds
there) or a cell lacks bounds.

With the per-cell sound *lines* lower(s) <= φ(s, z) <= upper(s) on box(c) × latents
(:mod:`reach.engine.bounds.cell_lines`, stored beside the constant bounds), the same hull is
taken over the cells of min / max over box(c) ∩ γ of (lower − a·s − b) and (upper − a·s −
b), linear in s, so corner logic gives them exactly; each cell's side is the tighter of the
line's and the constant's (both valid, :func:`residual_bounds_from_lines`). This keeps how
φ moves with s inside a cell, which the constants lose.

The reach step that uses this U (the sampled U kept when it contains the proven one, γ grown
towards the escape when the set leaves it) is :mod:`reach.engine.proofs.bounded_u_step`.

γ is clipped to the grid (``clip_to_grid``, default): the bounds exist only on grid cells, and
a γ that crosses the grid's edge (the paper's γ often does at the p and θ ends) would otherwise
leave the cell undecided. Sound: U holds on γ ∩ grid, and a trajectory of the network loop
follows the abstract loop until it first leaves that region, so it stays in the computed sets
until then. If those sets stay in γ ∩ grid the step stands as above; if a set that left reaches
past the grid's edge the cell is ``verified_unresolved`` with ``leaves_grid`` (unsafe, as the
pipeline marks a set leaving the grid); otherwise γ grows towards the escape and is clipped
again.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import Mapping, Sequence

import numpy as np

from checker.errors import InputError
from reach.systems.closed_loop import ClosedLoopSystem

__all__ = ["BoundedUOptions", "CellReason", "ProofKind", "residual_bounds_from_cells",
           "residual_bounds_from_lines", "proven_u", "refit_from_bounds", "minimax_fit_from_bounds",
           "clip_to_grid", "loose_cells"]

ControlBoundsMap = Mapping[int, tuple[float, float]]
# cell -> (lower, upper) lines (α..., β) in state units (reach.engine.bounds.cell_lines)
ControlLinesMap = Mapping[int, tuple[Sequence[float], Sequence[float]]]


class CellReason(str, Enum):
    """Why a cell of the bounds pass ends as it does (the value is what the store holds)."""

    CERTIFIED = "certified"                      # proven U, reach inside γ and the grid
    LEAVES_GRID = "leaves_grid"                  # a reach set reaches past the grid: unsafe
    LEFT_GAMMA = "left_gamma_with_proven_U"      # still leaves γ after the growths: unsafe
    UNDECIDED = "undecided"                      # no bounds on (the grown) γ: nothing claimed
    REACH_FAILED = "reach_failed"                # the reach step gave no set to grow towards
    NOT_CHECKED = "not_checked"                  # unsafe in the sampled graph already


class ProofKind(str, Enum):
    """What proves a cell's U."""

    LINES = "cell-lines"          # per-cell sound lines (with the constant bounds)
    CONSTANT = "cell-bounds"      # per-cell constant bounds [φ_lo, φ_hi]


@dataclass(frozen=True)
class BoundedUOptions:
    """Options of the cell-bounds verified-U pass."""

    gamma_retries: int = field(default=3, metadata={
        "help": "times γ is grown towards the escape when the reach set with the sound U "
                "leaves it (0 = never: such a cell is verified_unresolved)"})
    bloat: float = field(default=0.2, metadata={
        "help": "widening of the escaping sets when γ grows, as a fraction of their width"})
    skip_unsafe: bool = field(default=True, metadata={
        "help": "do not check cells already unsafe in the sampled graph"})
    clip_to_grid: bool = field(default=True, metadata={
        "help": "use γ ∩ grid as the region (the bounds exist only on the grid; a set that "
                "reaches the grid's edge leaves the grid: unsafe)"})
    refit: bool = field(default=True, metadata={
        "help": "when γ grows, also try a linear model refit to the bounds on the larger γ "
                "and keep the one with the narrower proven U"})

    def __post_init__(self) -> None:
        if not isinstance(self.gamma_retries, int) or not 0 <= self.gamma_retries <= 20:
            raise InputError(f"gamma_retries must be an integer in [0, 20], got "
                             f"{self.gamma_retries!r}", where="--gamma-retries", fix="e.g. 3")
        if not isinstance(self.bloat, (int, float)) or not 0.0 <= self.bloat <= 10.0:
            raise InputError(f"bloat must be in [0, 10], got {self.bloat!r}",
                             where="--bloat", fix="e.g. 0.2")

    def to_dict(self) -> dict:
        """Plain dict (for the pass hash)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


def clip_to_grid(grid, gamma: np.ndarray) -> np.ndarray:
    """γ ∩ the grid's box (the cell box, inside both, keeps it non-empty)."""
    return np.stack([np.maximum(gamma[:, 0], grid.low), np.minimum(gamma[:, 1], grid.high)],
                    axis=1)


def _linear_range(grid, gamma: np.ndarray, cells: list[int], a: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) of a·s over box(c) ∩ γ for each cell c, (C,) each."""
    boxes = grid.boxes(cells)                                            # (C, d, 2)
    part = np.stack([np.maximum(boxes[:, :, 0], gamma[:, 0]),
                     np.minimum(boxes[:, :, 1], gamma[:, 1])], axis=2)  # box(c) ∩ γ
    ends = part * a[None, :, None]                                       # a_i · (lo_i, hi_i)
    return ends.min(axis=2).sum(axis=1), ends.max(axis=2).sum(axis=1)


def loose_cells(system: ClosedLoopSystem, gamma: np.ndarray, slope: np.ndarray,
                intercept: float, bounds: ControlBoundsMap, seen: ControlBoundsMap,
                margin: float) -> list[int]:
    """Cells of γ (clipped to the grid) whose bounds widen U by more than ``margin`` [deg].

    U over γ is the hull over γ's cells of [φ_lo(c) − max a·s − b, φ_hi(c) − min a·s − b]; the
    same hull of the values the network was *seen* to take (``seen``: real network values, so
    no sound U can be narrower) is what a perfect bound would give. A cell whose side lies
    more than ``margin`` beyond that hull widens U by its own looseness: refining its bounds
    (a larger branch-and-bound budget) is what can narrow U. Cells without bounds are listed
    too (they must be computed first). Used by ``reach refine-list``; nothing here is a claim.
    """
    grid = system.grid
    gamma = clip_to_grid(grid, np.asarray(gamma, dtype=float))
    cells, _ = grid.cells_touching(gamma)
    missing = [k for k in cells if k not in bounds or k not in seen]
    have = [k for k in cells if k in bounds and k in seen]
    if not have:
        return sorted(missing)
    lin_min, lin_max = _linear_range(grid, gamma, have, np.asarray(slope, dtype=float))
    phi = np.array([bounds[k] for k in have], dtype=float)
    obs = np.array([seen[k] for k in have], dtype=float)
    lo, hi = phi[:, 0] - lin_max - intercept, phi[:, 1] - lin_min - intercept
    obs_lo, obs_hi = obs[:, 0] - lin_max - intercept, obs[:, 1] - lin_min - intercept
    bad = (hi > obs_hi.max() + margin) | (lo < obs_lo.min() - margin)
    return sorted(missing + [k for k, b in zip(have, bad) if b])


def residual_bounds_from_cells(system: ClosedLoopSystem, gamma: np.ndarray, slope: np.ndarray,
                               intercept: float, bounds: ControlBoundsMap
                               ) -> tuple[float, float] | None:
    """Sound U of φ − (slope·s + intercept) over γ × latents (module docstring), or None."""
    grid = system.grid
    gamma = np.asarray(gamma, dtype=float)
    cells, leaves = grid.cells_touching(gamma)
    if leaves or not cells or any(k not in bounds for k in cells):
        return None
    a = np.asarray(slope, dtype=float)
    lin_min, lin_max = _linear_range(grid, gamma, cells, a)
    phi = np.array([bounds[k] for k in cells], dtype=float)              # (C, 2)
    lo = float(np.min(phi[:, 0] - lin_max - intercept))
    hi = float(np.max(phi[:, 1] - lin_min - intercept))
    mag = float(np.max(np.abs(phi)) + np.sum(np.abs(a) * np.max(np.abs(gamma), axis=1))
                + abs(intercept))
    pad = 1e-9 + 1e-12 * mag
    return float(np.nextafter(lo - pad, -np.inf)), float(np.nextafter(hi + pad, np.inf))


def residual_bounds_from_lines(system: ClosedLoopSystem, gamma: np.ndarray, slope: np.ndarray,
                               intercept: float, lines: ControlLinesMap,
                               bounds: ControlBoundsMap | None = None
                               ) -> tuple[float, float] | None:
    """Sound U of φ − (slope·s + intercept) over γ × latents from per-cell sound *lines*.

    ``lines``: cell -> (lower, upper), each (α..., β) in state units with α·s + β bounding φ
    from below / above on box(c) × latents (:mod:`reach.engine.bounds.cell_lines`, which says
    why they are sound). For s in part(c) = box(c) ∩ γ and any latent z,

        φ(s, z) − a·s − b >= (α_lo − a)·s + β_lo − b >= min over part(c) of the same,

    a linear function of s whose minimum over the box part(c) is the sum over the states of
    min((α_lo − a)_i lo_i, (α_lo − a)_i hi_i) (corner logic; the upper side takes max). With
    ``bounds`` (the constant [φ_lo, φ_hi] of the same cells) each cell's side is also
    compared with the constant one (:func:`residual_bounds_from_cells`) and the tighter
    kept: both are valid lower bounds of the same quantity on part(c), so their max is, and
    this U is never wider than the constant-bounds U (cells without constant bounds use
    their lines alone). γ is covered by the cells touching it
    (the grid's cells tile the grid), so the hull over them is a U over γ. The result is
    widened by a pad of 1e-9 deg + 1e-12 of the magnitudes involved, far above the float64
    rounding of these few operations (each below 1e-15 relative); the lines and the bounds
    carry their own float32 margins. None when γ leaves the grid or a cell lacks lines (or,
    with ``bounds``, bounds).
    """
    grid = system.grid
    gamma = np.asarray(gamma, dtype=float)
    cells, leaves = grid.cells_touching(gamma)
    if leaves or not cells or any(k not in lines for k in cells):
        return None
    a = np.asarray(slope, dtype=float)
    boxes = grid.boxes(cells)                                               # (C, d, 2)
    part = np.stack([np.maximum(boxes[:, :, 0], gamma[:, 0]),
                     np.minimum(boxes[:, :, 1], gamma[:, 1])], axis=2)     # box(c) ∩ γ
    low = np.stack([np.asarray(lines[k][0], dtype=float) for k in cells])  # (C, d + 1)
    upp = np.stack([np.asarray(lines[k][1], dtype=float) for k in cells])
    d_lo, d_hi = low[:, :-1] - a, upp[:, :-1] - a
    e_lo, e_hi = d_lo[:, :, None] * part, d_hi[:, :, None] * part          # (C, d, 2)
    lo_c = e_lo.min(axis=2).sum(axis=1) + low[:, -1] - intercept
    hi_c = e_hi.max(axis=2).sum(axis=1) + upp[:, -1] - intercept
    s_max = np.max(np.abs(gamma), axis=1)
    mag = float(np.max(np.abs(low[:, -1]) + np.abs(upp[:, -1]) +
                       (np.abs(d_lo) + np.abs(d_hi)) @ s_max) + abs(intercept))
    have = [i for i, k in enumerate(cells) if bounds is not None and k in bounds]
    if have:                # the constant bounds where the cells have them (never wider)
        sub = [cells[i] for i in have]
        lin_min, lin_max = _linear_range(grid, gamma, sub, a)
        phi = np.array([bounds[k] for k in sub], dtype=float)
        lo_c[have] = np.maximum(lo_c[have], phi[:, 0] - lin_max - intercept)
        hi_c[have] = np.minimum(hi_c[have], phi[:, 1] - lin_min - intercept)
        mag += float(np.max(np.abs(phi)) + np.sum(np.abs(a) * s_max))
    pad = 1e-9 + 1e-12 * mag
    lo, hi = (float(np.nextafter(float(lo_c.min()) - pad, -np.inf)),
              float(np.nextafter(float(hi_c.max()) + pad, np.inf)))
    if len(have) == len(cells):       # and inside the constant-bounds U, pads included
        u_c = residual_bounds_from_cells(system, gamma, a, intercept, bounds)
        if u_c is not None:
            lo, hi = max(lo, u_c[0]), min(hi, u_c[1])
    return lo, hi


def refit_from_bounds(system: ClosedLoopSystem, gamma: np.ndarray, bounds: ControlBoundsMap,
                      lines: ControlLinesMap | None = None
                      ) -> tuple[np.ndarray, float] | None:
    """A linear model a·s + b for γ from the stored bounds alone (no network call).

    Least squares, weighted by the area of box(c) ∩ γ, of the middle of each cell's bounds at
    the centre of box(c) ∩ γ (the middle of its two lines there, else of [φ_lo, φ_hi]). Only
    *chooses* the model: U is then proven for it like for any a, b. None with fewer cells
    than unknowns or a cell without bounds."""
    grid = system.grid
    gamma = np.asarray(gamma, dtype=float)
    cells, _ = grid.cells_touching(gamma)
    cells = [k for k in cells if k in bounds or (lines is not None and k in lines)]
    d = gamma.shape[0]
    if len(cells) < d + 1:
        return None
    boxes = grid.boxes(cells)
    part = np.stack([np.maximum(boxes[:, :, 0], gamma[:, 0]),
                     np.minimum(boxes[:, :, 1], gamma[:, 1])], axis=2)
    centre = 0.5 * (part[:, :, 0] + part[:, :, 1])
    weight = np.prod(np.maximum(part[:, :, 1] - part[:, :, 0], 0.0), axis=1)
    y = np.empty(len(cells))
    for i, k in enumerate(cells):
        if lines is not None and k in lines:
            lo, hi = (np.asarray(v, dtype=float) for v in lines[k])
            y[i] = 0.5 * (lo[:-1] @ centre[i] + lo[-1] + hi[:-1] @ centre[i] + hi[-1])
        else:
            y[i] = 0.5 * (bounds[k][0] + bounds[k][1])
    w = np.sqrt(weight)
    design = np.concatenate([centre, np.ones((len(cells), 1))], axis=1) * w[:, None]
    coef, *_ = np.linalg.lstsq(design, y * w, rcond=None)
    if not np.all(np.isfinite(coef)):
        return None
    return coef[:-1], float(coef[-1])


def minimax_fit_from_bounds(system: ClosedLoopSystem, gamma: np.ndarray,
                            bounds: ControlBoundsMap, lines: ControlLinesMap | None = None
                            ) -> tuple[np.ndarray, float] | None:
    """The linear model a·s + b for γ whose U from the stored bounds is narrowest (no network
    call): a minimax (Chebyshev) fit to the bounds, where least squares fits their middles.

    U over γ is the hull over γ's cells c of [min over part(c) of (lower_c − a·s), max over
    part(c) of (upper_c − a·s)] − b, part(c) = box(c) ∩ γ, lower_c / upper_c the cell's lines
    (constant bounds: lines of slope 0). Both ends are linear in s on the box part(c), so
    their extremes lie at its corners, and U's width is the optimum of the linear program

        min t_hi − t_lo  s.t.  upper_c(v) − a·v <= t_hi,  lower_c(v) − a·v >= t_lo
                               for every cell c of γ and corner v of part(c),

    in (a, t_lo, t_hi) (HiGHS); b = (t_lo + t_hi) / 2 centres U on 0. Only *chooses* the model:
    U is then proven for it like for any a, b (:func:`proven_u`), so neither the solver's
    tolerance nor the choice of b touches soundness. None without bounds on some cell of γ
    or when the solver fails."""
    from scipy.optimize import linprog

    grid = system.grid
    gamma = np.asarray(gamma, dtype=float)
    cells, leaves = grid.cells_touching(gamma)
    if leaves or not cells:
        return None
    d = gamma.shape[0]
    flat = np.zeros(d + 1)
    low, upp = [], []
    for k in cells:
        if lines is not None and k in lines:
            low.append(np.asarray(lines[k][0], dtype=float))
            upp.append(np.asarray(lines[k][1], dtype=float))
        elif k in bounds:
            low.append(flat + np.r_[np.zeros(d), bounds[k][0]])
            upp.append(flat + np.r_[np.zeros(d), bounds[k][1]])
        else:
            return None
    low_a, upp_a = np.stack(low), np.stack(upp)                          # (C, d + 1)
    boxes = grid.boxes(cells)
    part = np.stack([np.maximum(boxes[:, :, 0], gamma[:, 0]),
                     np.minimum(boxes[:, :, 1], gamma[:, 1])], axis=2)    # (C, d, 2)
    pick = np.array(list(itertools.product((0, 1), repeat=d)))           # (2^d, d)
    corners = part[:, np.arange(d)[None, :], pick]                       # (C, 2^d, d)
    v = corners.reshape(-1, d)
    upper_v = np.einsum("cvd,cd->cv", corners, upp_a[:, :-1]).ravel() + \
        np.repeat(upp_a[:, -1], pick.shape[0])
    lower_v = np.einsum("cvd,cd->cv", corners, low_a[:, :-1]).ravel() + \
        np.repeat(low_a[:, -1], pick.shape[0])
    n = v.shape[0]
    # variables (a_1..a_d, t_lo, t_hi); rows: −a·v − t_hi <= −upper(v),  a·v + t_lo <= lower(v)
    a_ub = np.block([[-v, np.zeros((n, 1)), -np.ones((n, 1))],
                     [v, np.ones((n, 1)), np.zeros((n, 1))]])
    b_ub = np.concatenate([-upper_v, lower_v])
    cost = np.r_[np.zeros(d), -1.0, 1.0]
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, bounds=[(None, None)] * (d + 2), method="highs")
    if res.status != 0 or not np.all(np.isfinite(res.x)):
        return None
    return np.asarray(res.x[:d], dtype=float), float(0.5 * (res.x[d] + res.x[d + 1]))


def proven_u(system: ClosedLoopSystem, gamma: np.ndarray, slope: np.ndarray, intercept: float,
             bounds: ControlBoundsMap, lines: ControlLinesMap | None = None
             ) -> tuple[tuple[float, float] | None, ProofKind | None]:
    """(sound U over γ, what proves it): from the lines (with the constant bounds where the
    cells have them) when every cell of γ has lines, else from the constant bounds."""
    if lines is not None:
        u = residual_bounds_from_lines(system, gamma, slope, intercept, lines, bounds)
        if u is not None:
            return u, ProofKind.LINES
    u = residual_bounds_from_cells(system, gamma, slope, intercept, bounds)
    return u, (None if u is None else ProofKind.CONSTANT)
