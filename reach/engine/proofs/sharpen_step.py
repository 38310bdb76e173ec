"""More sound proofs of one certified cell's step, from the same sound bounds: fewer successors.

A certified cell holds one proof: a model a·s + b, a U proven over a region γ (from the sound
cell bounds or by the checker), and one reach step from the whole cell that stays in γ. Its
successors are the cells that step's final set meets. Where that set reaches a cell unsafe in
the certified graph, the cell is lost to P1 although the loss may come from the proof, not the
loop: a region grown large (the proven U is a hull over all of γ's cells), a model fitted by
least squares, a whole-cell initial set. This module builds more proofs of the same step from
the same bounds and lines (no network call), each on its own footing:

* **sub-boxes**: the cell's box is split into ``split`` parts per state (edges
  ``linspace(lo, hi, split + 1)``, so the parts' closed boxes cover the cell exactly); each part
  is reached on its own (a smaller initial set: less wrapping, less linearization error);
* **minimax model**: per region, besides the cell's own model, the model whose U from the
  bounds is narrowest (:func:`reach.engine.proofs.bounded_u.minimax_fit_from_bounds`);
* **shrunk regions**: after a step that stays in its region, the region is shrunk to the hull
  of that step's sets widened by ``margin`` of their width per side (inside the old region), the
  minimax model fitted there and U proven there again (a smaller region: a narrower U), at most
  ``shrinks`` shrunk regions per part, made from the accepted proofs in the order they come.

Why the result is sound. Every candidate is a model (a, b), a region R inside the grid with
U_R proven over R × latents from the sound bounds (:func:`reach.engine.proofs.bounded_u.proven_u`,
which says why), and a sound reach step (:func:`reach.engine.reach_step.reachability.reach_step_batch`)
of the abstract loop φ = a·s + b + u, u(t) ∈ U_R, from a part P, every time-interval set inside
R. A true trajectory from x0 ∈ P follows the abstract loop while it is in R (there φ − a·s − b ∈
U_R), so it cannot leave R during the step (it would first have to leave a set inside R) and it
ends in the final set F, inside the closed cells that F meets (:mod:`reach.engine.reach_step.successors`,
exact or over-approximate). So *each* accepted candidate of P gives successors S_i that every
trajectory from P ends in, and so does their intersection: the end point x lies in every F_i,
so every closed cell holding x is in every S_i. The parts cover the cell, so the union over the
parts of those intersections holds every end point of the cell. A part with no accepted
candidate leaves the cell without a new proof (None). The caller may intersect the result with
the cell's own successors: both hold every end point, by the same argument.

Nothing here decides which cells are tried; :mod:`reach.passes.sharpen` picks the cells that cost P1.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Sequence

import numpy as np

from reach.engine.proofs.bounded_u import (ControlBoundsMap, ControlLinesMap, clip_to_grid,
                                        minimax_fit_from_bounds, proven_u)
from reach.engine.cell_step import boxes_leave_grid, reach_boxes
from reach.engine.reach_step.reachability import ReachOptions, reach_step_batch
from reach.base.verdicts import ReachStatus
from reach.engine.reach_step.successors import successor_cells
from checker.errors import InputError
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["SharpenOptions", "SharpenedCell", "sharpen_cell", "sharpen_cells", "split_box"]


@dataclass(frozen=True)
class SharpenOptions:
    """How many more proofs a cell gets (all from the same bounds)."""

    split: int = field(default=2, metadata={
        "help": "parts per state the cell's box is split into, each reached on its own"})
    shrinks: int = field(default=3, metadata={
        "help": "times a part's region is shrunk to its reach sets (and U proven there again)"})
    margin: float = field(default=0.1, metadata={
        "help": "widening of the reach sets' hull when a region shrinks, per side, as a "
                "fraction of its width"})
    minimax: bool = field(default=True, metadata={
        "help": "also try the model whose U from the bounds is narrowest on each region"})

    def __post_init__(self) -> None:
        for name, ok, rule in (
                ("split", isinstance(self.split, int) and 1 <= self.split <= 8,
                 "an integer in [1, 8]"),
                ("shrinks", isinstance(self.shrinks, int) and 0 <= self.shrinks <= 10,
                 "an integer in [0, 10]"),
                ("margin", isinstance(self.margin, (int, float)) and 0.0 <= self.margin <= 10.0,
                 "in [0, 10]")):
            if not ok:
                raise InputError(f"sharpen {name} must be {rule}, got {getattr(self, name)!r}",
                                 where="--sharpen-" + name, fix=f"give {rule}")

    def to_dict(self) -> dict:
        """Plain dict (for the pass hash)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class SharpenedCell:
    """The successors every proof of the parts shares (cell numbers, sorted), and counts."""

    successors: list[int]
    parts: int
    proofs: int                     # accepted candidates over all parts


@dataclass
class _Candidate:
    slope: np.ndarray
    intercept: float
    region: np.ndarray
    u: tuple[float, float]


def split_box(box: np.ndarray, parts: int) -> list[np.ndarray]:
    """The ``parts``^d boxes of a grid split of ``box`` (d, 2): shared faces are the same floats
    and the outer faces are the box's own, so their closed boxes cover it exactly."""
    box = np.asarray(box, dtype=float)
    edges = []
    for lo, hi in box:
        e = np.linspace(lo, hi, parts + 1)
        e[0], e[-1] = lo, hi
        edges.append(e)
    out = []
    for idx in np.ndindex(*(parts,) * box.shape[0]):
        out.append(np.array([[edges[i][j], edges[i][j + 1]] for i, j in enumerate(idx)]))
    return out


def _candidate(system: ClosedLoopSystem, region: np.ndarray, slope, intercept,
               bounds: ControlBoundsMap, lines: ControlLinesMap | None) -> _Candidate | None:
    if slope is None:
        return None
    u, _ = proven_u(system, region, np.asarray(slope, dtype=float), float(intercept), bounds,
                    lines)
    return None if u is None else _Candidate(np.asarray(slope, dtype=float), float(intercept),
                                             region, u)


def _minimax(system, region, bounds, lines, options: SharpenOptions) -> _Candidate | None:
    if not options.minimax:
        return None
    fit = minimax_fit_from_bounds(system, region, bounds, lines)
    return None if fit is None else _candidate(system, region, fit[0], fit[1], bounds, lines)


def _shrunk(system: ClosedLoopSystem, rr, region: np.ndarray, margin: float) -> np.ndarray:
    """The hull of a step's sets widened by ``margin`` of its width per side, inside ``region``."""
    sets = reach_boxes(rr, region.shape[0])
    lo, hi = sets[:, :, 0].min(axis=0), sets[:, :, 1].max(axis=0)
    width = hi - lo
    return clip_to_grid(system.grid, np.stack([np.maximum(lo - margin * width, region[:, 0]),
                                               np.minimum(hi + margin * width, region[:, 1])],
                                              axis=1))


def sharpen_cell(system: ClosedLoopSystem, box: np.ndarray, gamma: np.ndarray, slope,
                 intercept: float, bounds: ControlBoundsMap, lines: ControlLinesMap | None,
                 reach_options: ReachOptions, options: SharpenOptions | None = None
                 ) -> SharpenedCell | None:
    """The successors all accepted proofs of each part share, united over the parts (module
    docstring: why they hold every end point of the cell), or None when some part has no
    accepted proof. ``gamma``, ``slope``, ``intercept``: the cell's own region and model."""
    options = options or SharpenOptions()
    grid = system.grid
    region = clip_to_grid(grid, np.asarray(gamma, dtype=float))
    first = [c for c in (_candidate(system, region, slope, intercept, bounds, lines),
                         _minimax(system, region, bounds, lines, options)) if c is not None]
    if not first:
        return None
    parts = split_box(box, options.split)
    kept: list[set[int] | None] = [None] * len(parts)
    proofs = 0
    spawned = [0] * len(parts)          # shrunk regions made per part (at most options.shrinks)
    # (part index, candidate); one batch of reach steps per round
    pending = [(i, c) for i in range(len(parts)) for c in first]
    while pending:
        steps = reach_step_batch(
            system.plant, [LinearControllerModel(slope=c.slope, intercept=c.intercept,
                                                 residual_bounds=tuple(c.u))
                           for _, c in pending],
            [parts[i] for i, _ in pending], system.step_s, reach_options,
            [c.region for _, c in pending])
        nxt = []
        for (i, c), rr in zip(pending, steps):
            if rr.status is not ReachStatus.OK:
                continue
            d = c.region.shape[0]
            succ, leaves = successor_cells(grid, rr.final_set, rr.final_box,
                                           reach_options.successors_from_set)
            if leaves or boxes_leave_grid(grid, reach_boxes(rr, d)):
                continue
            proofs += 1
            kept[i] = set(succ) if kept[i] is None else kept[i] & set(succ)
            if spawned[i] < options.shrinks:     # every accepted proof may spawn a shrink
                smaller = _shrunk(system, rr, c.region, options.margin)
                if np.any(smaller[:, 0] > c.region[:, 0]) or \
                        np.any(smaller[:, 1] < c.region[:, 1]):
                    cand = _minimax(system, smaller, bounds, lines, options) or \
                        _candidate(system, smaller, c.slope, c.intercept, bounds, lines)
                    if cand is not None:
                        spawned[i] += 1
                        nxt.append((i, cand))
        pending = nxt
    if any(s is None for s in kept):
        return None
    return SharpenedCell(sorted(set().union(*kept)), len(parts), proofs)


def sharpen_cells(system: ClosedLoopSystem, items: Sequence[tuple[int, dict]],
                  bounds: ControlBoundsMap, lines: ControlLinesMap | None,
                  reach_options: ReachOptions, options: SharpenOptions | None = None
                  ) -> list[tuple[int, SharpenedCell | None]]:
    """:func:`sharpen_cell` of each (k, cell dict with ``box``, ``gamma``, ``slope``,
    ``intercept``), in the order given."""
    return [(k, sharpen_cell(system, np.asarray(c["box"], dtype=float), c["gamma"], c["slope"],
                             c["intercept"], bounds, lines, reach_options, options))
            for k, c in items]
