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
(:mod:`reach.algorithms.cell_lines`, stored beside the constant bounds), the same hull is
taken over the cells of min / max over box(c) ∩ γ of (lower − a·s − b) and (upper − a·s −
b), linear in s, so corner logic gives them exactly; each cell's side is the tighter of the
line's and the constant's (both valid, :func:`residual_bounds_from_lines`). This keeps how
φ moves with s inside a cell, which the constants lose.

Then, as in ``verified_step``: if this U lies inside the stored (sampled) U, the sampled U is
itself proven and the stored reach step stands; otherwise the sound reach step is redone with
the new U and region γ. When that reach set leaves γ, γ is grown towards the escape (as
``--gamma-growth escape``: hull of γ and the escaping sets, widened by the pipeline's initial
bf), U is recomputed for the larger γ from the same bounds, for the stored model a, b and (with
``refit``) for a model refit to the bounds on the larger γ (:func:`refit_from_bounds`, a
weighted least-squares fit to the middle of the cells' bounds, no network call), keeping the
narrower U: U is sound for *any* fixed a, b, so which one is used only decides how tight it is,
and the refit model is recorded with the cell. The step is redone, at most ``gamma_retries``
times; still leaving: ``verified_unresolved`` (unsafe). Each accepted result is a sound reach
step of a model whose U is proven over its region, so its successors are sound. Every cell
records why it ends so (:class:`CellReason`: certified, leaves_grid,
left_gamma_with_proven_U, undecided, reach_failed, not_checked) and what proves its U
(:class:`ProofKind`: cell-lines or cell-bounds).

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

import time
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import Mapping, Sequence

import numpy as np

from reach.algorithms.cell_step import boxes_leave_grid, grow_towards, reach_boxes
from reach.algorithms.reachability import ReachOptions, ReachStatus, reach_step
from reach.algorithms.successors import successor_cells
from reach.algorithms.verified_step import VerifiedCell, VerifiedStatus
from reach.cells import cell_number
from reach.errors import InputError
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["BoundedUOptions", "CellReason", "ProofKind", "residual_bounds_from_cells",
           "residual_bounds_from_lines", "proven_u", "refit_from_bounds",
           "verify_cell_from_bounds", "clip_to_grid", "loose_cells"]

ControlBoundsMap = Mapping[int, tuple[float, float]]
# cell -> (lower, upper) lines (α..., β) in state units (reach.algorithms.cell_lines)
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
    boxes = np.stack([grid.box(k) for k in cells])                       # (C, d, 2)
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
    from below / above on box(c) × latents (:mod:`reach.algorithms.cell_lines`, which says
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
    boxes = np.stack([grid.box(k) for k in cells])                          # (C, d, 2)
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
    boxes = np.stack([grid.box(k) for k in cells])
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


def verify_cell_from_bounds(system: ClosedLoopSystem, k: int, model: dict,
                            bounds: ControlBoundsMap, reach_options: ReachOptions,
                            options: BoundedUOptions | None = None,
                            lines: ControlLinesMap | None = None) -> VerifiedCell:
    """The verified-U outcome of cell k from the per-cell sound control bounds (and, when
    given, the per-cell sound lines: a tighter U, :func:`residual_bounds_from_lines`).

    Records why the cell ends as it does (``reason``, a :class:`CellReason` value) and what
    proves its U (``proof``, a :class:`ProofKind` value); after a refit (``model``) the
    slope and intercept U is proven for."""
    options = options or BoundedUOptions()
    t0, c0 = time.monotonic(), time.process_time()

    def done(status, u, succ, leaves, rounds, grew, reason, proof=None, rr=None, region=None,
             refit=None) -> VerifiedCell:
        out = VerifiedCell(k, status, u, succ, leaves, rounds, grew, time.monotonic() - t0,
                           [], rr)
        out.cpu_seconds = time.process_time() - c0
        out.reason = reason.value
        out.proof = None if proof is None else proof.value
        out.model = refit
        if region is not None:         # the (clipped, grown) γ: `reach refine-list` reads it
            out.gamma = np.asarray(region, dtype=float).tolist()
        return out

    if options.skip_unsafe and (model["status"] != "ok" or model["leaves_grid"]):
        return done(VerifiedStatus.NOT_CHECKED, None, [], True, 0, False, CellReason.NOT_CHECKED)
    slope = np.asarray(model["slope"], dtype=float)
    b = float(model["intercept"])
    gamma = np.asarray(model["gamma"], dtype=float)
    if options.clip_to_grid:
        gamma = clip_to_grid(system.grid, gamma)
    u, proof = proven_u(system, gamma, slope, b, bounds, lines)
    if u is None:
        return done(VerifiedStatus.UNDECIDED, None, [], True, 1, False, CellReason.UNDECIDED)
    u_s = [float(v) for v in model["U"]]
    if model["status"] == "ok" and u_s[0] <= u[0] and u[1] <= u_s[1]:
        # the sampled U contains a proven U: it is proven itself and the stored step stands
        succ = [cell_number(s) for s in model["successors"]]
        leaves = bool(model["leaves_grid"])
        return done(VerifiedStatus.VERIFIED, u_s, succ, leaves, 1, False,
                    CellReason.LEAVES_GRID if leaves else CellReason.CERTIFIED, proof)
    box = np.asarray(model["box"], dtype=float)
    rr, attempt, refit = None, 0, None
    reason = CellReason.LEFT_GAMMA
    for attempt in range(options.gamma_retries + 1):
        lin = LinearControllerModel(slope=slope, intercept=b, residual_bounds=tuple(u))
        rr = reach_step(system.plant, lin, box, system.step_s, reach_options, region=gamma)
        if rr.status is ReachStatus.OK:
            succ, final_leaves = successor_cells(system.grid, rr.final_set, rr.final_box,
                                                  reach_options.successors_from_set)
            leaves = bool(boxes_leave_grid(system.grid, reach_boxes(rr, gamma.shape[0])) or
                          final_leaves)
            return done(VerifiedStatus.VERIFIED, list(u), list(succ), leaves, attempt + 1,
                        True, CellReason.LEAVES_GRID if leaves else CellReason.CERTIFIED,
                        proof, rr, gamma, refit)
        if attempt == options.gamma_retries:
            break
        escaped = reach_boxes(rr, gamma.shape[0])
        if not escaped.shape[0]:          # failed before any set: nothing to grow towards
            reason = CellReason.REACH_FAILED
            break
        if options.clip_to_grid and boxes_leave_grid(system.grid, escaped):
            reason = CellReason.LEAVES_GRID   # the sets reach past the grid's edge: unsafe
            break
        grown = grow_towards(gamma, np.stack([escaped[:, :, 0].min(axis=0),
                                              escaped[:, :, 1].max(axis=0)], axis=1),
                             options.bloat)
        if options.clip_to_grid:
            grown = clip_to_grid(system.grid, grown)
        best = _narrowest(system, grown, [(slope, b)] + (
            [refit_from_bounds(system, grown, bounds, lines)] if options.refit else []),
            bounds, lines)
        if best is None:                  # γ grew past the grid (unclipped) or lacks bounds
            reason = CellReason.UNDECIDED
            break
        u, proof, (new_slope, new_b) = best
        if new_b != b or np.any(new_slope != slope):
            refit = {"slope": [float(v) for v in new_slope], "intercept": float(new_b)}
        gamma, slope, b = grown, np.asarray(new_slope, dtype=float), float(new_b)
    return done(VerifiedStatus.VERIFIED_UNRESOLVED, list(u), [], True, attempt + 1, True,
                reason, proof, rr, gamma, refit)


def _narrowest(system, gamma, models, bounds, lines):
    """(U, proof, (slope, intercept)) of the candidate model with the narrowest proven U on
    γ (any fixed model is sound; the narrowest leaves the reach step the most room), or None
    when no candidate has one."""
    best = None
    for m in models:
        if m is None:
            continue
        u, proof = proven_u(system, gamma, m[0], m[1], bounds, lines)
        if u is not None and (best is None or u[1] - u[0] < best[0][1] - best[0][0]):
            best = (u, proof, m)
    return best
