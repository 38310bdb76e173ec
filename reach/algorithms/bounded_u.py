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

Then, as in ``verified_step``: if this U lies inside the stored (sampled) U, the sampled U is
itself proven and the stored reach step stands; otherwise the sound reach step is redone with
the new U and region γ. When that reach set leaves γ, γ is grown towards the escape (as
``--gamma-growth escape``: hull of γ and the escaping sets, widened by the pipeline's initial
bf), U is recomputed for the larger γ from the same bounds (the linear model a, b is kept: U is
sound for any fixed a, b) and the step is redone, at most ``gamma_retries`` times; still leaving:
``verified_unresolved`` (unsafe). Each accepted result is a sound reach step of a model whose U
is proven over its region, so its successors are sound.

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
from typing import Mapping

import numpy as np

from reach.algorithms.cell_step import boxes_leave_grid, grow_towards, reach_boxes
from reach.algorithms.reachability import ReachOptions, ReachStatus, reach_step
from reach.algorithms.verified_step import VerifiedCell, VerifiedStatus
from reach.cells import cell_number
from reach.errors import InputError
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["BoundedUOptions", "residual_bounds_from_cells", "verify_cell_from_bounds",
           "clip_to_grid", "loose_cells"]

ControlBoundsMap = Mapping[int, tuple[float, float]]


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


def verify_cell_from_bounds(system: ClosedLoopSystem, k: int, model: dict,
                            bounds: ControlBoundsMap, reach_options: ReachOptions,
                            options: BoundedUOptions | None = None) -> VerifiedCell:
    """The verified-U outcome of cell k from the per-cell sound control bounds."""
    options = options or BoundedUOptions()
    t0, c0 = time.monotonic(), time.process_time()

    def done(status, u, succ, leaves, rounds, grew, rr=None, region=None) -> VerifiedCell:
        out = VerifiedCell(k, status, u, succ, leaves, rounds, grew, time.monotonic() - t0,
                           [], rr)
        out.cpu_seconds = time.process_time() - c0
        if region is not None:         # the (clipped, grown) γ: `reach refine-list` reads it
            out.gamma = np.asarray(region, dtype=float).tolist()
        return out

    if options.skip_unsafe and (model["status"] != "ok" or model["leaves_grid"]):
        return done(VerifiedStatus.NOT_CHECKED, None, [], True, 0, False)
    slope = np.asarray(model["slope"], dtype=float)
    b = float(model["intercept"])
    gamma = np.asarray(model["gamma"], dtype=float)
    if options.clip_to_grid:
        gamma = clip_to_grid(system.grid, gamma)
    u = residual_bounds_from_cells(system, gamma, slope, b, bounds)
    if u is None:
        return done(VerifiedStatus.UNDECIDED, None, [], True, 1, False)
    u_s = [float(v) for v in model["U"]]
    if model["status"] == "ok" and u_s[0] <= u[0] and u[1] <= u_s[1]:
        # the sampled U contains a proven U: it is proven itself and the stored step stands
        succ = [cell_number(s) for s in model["successors"]]
        return done(VerifiedStatus.VERIFIED, u_s, succ, bool(model["leaves_grid"]), 1, False)
    box = np.asarray(model["box"], dtype=float)
    rr, attempt = None, 0
    for attempt in range(options.gamma_retries + 1):
        lin = LinearControllerModel(slope=slope, intercept=b, residual_bounds=tuple(u))
        rr = reach_step(system.plant, lin, box, system.step_s, reach_options, region=gamma)
        if rr.status is ReachStatus.OK:
            succ, final_leaves = system.grid.cells_touching(np.asarray(rr.final_box))
            leaves = boxes_leave_grid(system.grid, reach_boxes(rr, gamma.shape[0])) or \
                final_leaves
            return done(VerifiedStatus.VERIFIED, list(u), list(succ), bool(leaves),
                        attempt + 1, True, rr, gamma)
        if attempt == options.gamma_retries:
            break
        escaped = reach_boxes(rr, gamma.shape[0])
        if not escaped.shape[0]:          # failed before any set: nothing to grow towards
            break
        if options.clip_to_grid and boxes_leave_grid(system.grid, escaped):
            break                         # the sets reach past the grid's edge: unsafe anyway
        grown = grow_towards(gamma, np.stack([escaped[:, :, 0].min(axis=0),
                                              escaped[:, :, 1].max(axis=0)], axis=1),
                             options.bloat)
        if options.clip_to_grid:
            grown = clip_to_grid(system.grid, grown)
        u_new = residual_bounds_from_cells(system, grown, slope, b, bounds)
        if u_new is None:                 # γ grew past the grid (unclipped) or lacks bounds
            break
        gamma, u = grown, u_new
    return done(VerifiedStatus.VERIFIED_UNRESOLVED, list(u), [], True, attempt + 1, True, rr,
                gamma)

