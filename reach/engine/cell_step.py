"""One graph transition per cell: simulate, fit γ and the linear model, reach, successors.

Paper loop (``runall_parallel.py``), per cell:

1. simulate ``n_sims`` closed-loop runs of one step (``simulate``);
2. γ = hull(cell, end points) widened by ``bloat`` per side; fit φ ≈ a·s + b + U over γ
   (``linearize``);
3. sound reachability of the abstract loop ṡ = f(s, a·s + b + u), u(t) ∈ U, over one step from
   the cell box, stopped as soon as a time-interval set leaves γ (``reach_step(region=γ)``);
4. if a set left γ: bloat ×= ``bloat_growth``, re-fit over the larger γ and redo, at most
   ``max_bloat_retries`` times; a cell that never fits is ``unresolved`` (and unsafe).
   With ``gamma_growth=escape`` γ instead grows only towards the states that left it
   (``grow_towards``), the bloat staying at its initial value;
5. successors = the cells the final set meets (closed boxes, shared faces count;
   ``successors``: the cells its box meets less those it provably misses).

Why the result is sound for the abstract loop: while every set stays in γ the linear model is
the one the verifier checks over γ × latents, so trajectories of the network loop whose control
lies in a·s + b + U stay in the computed sets (the engine's guarantee); the final set then lies
in the union of the listed successor cells or outside the grid (``leaves_grid``).

Two savings that do not change what a cell ends with: before each ``reach_step`` call the
abstract loop is simulated (``abstract_sim.escapes``); if a trajectory leaves γ the sound set
would too, so the call is skipped and γ grows at once. A retry re-fits over the larger γ from a
fresh uniform sample of it, reusing the old points that fall in the old γ (``linearize._draw``).
The simulations are not redone on a retry (the paper re-simulated; γ's hull stays the same).

With ``sim_stop`` / ``regression_stop`` (:class:`PipelineOptions`) steps 1 and 2 evaluate a
prefix of their rows, stopped once the end points' hull, respectively the fit, is stable
(``simulate``, ``linearize``); a retry draws as many regression rows as the cell's first fit.

Two choices stricter or cheaper than the paper, both only ever *remove* safe cells:
* ``leaves_grid`` is set when the final box *or any time-interval box* leaves the grid (the
  paper looked at the final set only; leaving the runway during the step is also unsafe).
* As in the paper, a cell whose sets leave γ *and* already leave the grid is not bloated further
  (it is unsafe either way); we report it as ``unresolved`` with ``leaves_grid`` true.

Glossary: bf -> ``bloat``, γ -> ``gamma``, U -> ``residual_bounds``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from enum import Enum
from typing import Any

import numpy as np

from reach.engine.abstraction.abstract_sim import escapes
from reach.engine.abstraction.linearize import LinearFit, gamma_box, linearize_batch
from reach.engine.abstraction.network_eval import NetworkEvaluator
from reach.engine.reach_step.reachability import ReachOptions, reach_step_batch
from reach.base.verdicts import ReachStatus
from reach.engine.abstraction.simulate import simulate
from reach.engine.reach_step.successors import successor_cells
from reach.graph.time_property import compact_time_boxes
from reach.base.cells import cell_name
from reach.base.options import GammaGrowth, PipelineOptions
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.grid import Grid
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["CellStatus", "CellResult", "cell_rng", "grow_towards", "model_fields", "reach_boxes",
           "boxes_leave_grid", "process_cells"]


class CellStatus(str, Enum):
    """Closed set of per-cell outcomes; the value is what the store and ``reach show`` print."""

    OK = "ok"
    UNRESOLVED = "unresolved"


@dataclass
class CellResult:
    """Everything one cell produced; ``model()`` is the store's/``reach show``'s JSON."""

    k: int
    index: tuple[int, ...]
    box: np.ndarray
    fit: LinearFit
    bloat: float
    retries: int
    status: CellStatus
    successors: list[int]
    leaves_grid: bool
    evaluations: int
    seconds: float
    reach: Any = field(default=None, repr=False)   # the last ReachResult (in memory only)
    sim_end: np.ndarray | None = field(default=None, repr=False)
    sim_cells: tuple[list[int], bool] = field(default=([], False), repr=False)
    time_boxes: dict | None = field(default=None, repr=False)  # systems with a time property

    def model(self) -> dict:
        """The cell model JSON (team interface #1)."""
        return {
            "id": cell_name(self.k), "index": list(self.index),
            "box": np.asarray(self.box).tolist(), "gamma": np.asarray(self.fit.gamma).tolist(),
            **model_fields(self.fit.slope, self.fit.intercept, self.fit.residual_bounds),
            "bloat": float(self.bloat),
            "successors": [cell_name(s) for s in self.successors],
            "leaves_grid": bool(self.leaves_grid), "status": self.status.value,
            "verified_U": None, "control_bounds": None,
        }

    def stats(self) -> dict:
        """Bookkeeping kept beside the model (not part of interface #1)."""
        fb = None if self.reach is None else np.asarray(self.reach.final_box).tolist()
        sim_cells, sim_leaves = self.sim_cells
        return {"retries": self.retries, "evaluations": self.evaluations,
                "seconds": self.seconds,
                "raw_residuals": np.asarray(self.fit.raw_residuals, dtype=float).tolist(),
                "final_box": fb,
                "reach_status": None if self.reach is None else self.reach.status.name,
                # the network loop's own sampled successors (evidence for `reach gap`)
                "sim_successors": sim_cells, "sim_leaves_grid": sim_leaves,
                **({} if self.time_boxes is None else {"time_boxes": self.time_boxes})}


def cell_rng(seed: int, k: int) -> np.random.Generator:
    """The random stream of cell k: independent of chunking and worker count.

    The abstract-loop pre-check draws from its own stream (seed, k, 1, attempt), so tuning it
    never changes the simulations or the fit.
    """
    return np.random.default_rng([seed, k])


def boxes_leave_grid(grid: Grid, boxes: np.ndarray) -> bool:
    """Whether any of the boxes (K, d, 2) reaches outside the grid."""
    boxes = np.asarray(boxes, dtype=float).reshape(-1, len(grid.shape), 2)
    if boxes.size == 0:
        return False
    return bool(np.any(boxes[:, :, 0] < np.array(grid.low)) or
                np.any(boxes[:, :, 1] > np.array(grid.high)))


def reach_boxes(res: Any, d: int) -> np.ndarray:
    """All boxes a reach result computed (time-interval boxes and the final box), (K, d, 2)."""
    parts = [np.asarray(res.interval_boxes, dtype=float).reshape(-1, d, 2)]
    if res.final_box is not None:
        parts.append(np.asarray(res.final_box, dtype=float)[None])
    return np.concatenate(parts)


def grow_towards(gamma: np.ndarray, escaped: np.ndarray, bloat: float) -> np.ndarray:
    """γ's next candidate under ``gamma_growth=escape``: hull(γ, escaped box widened by bloat).

    ``escaped`` (d, 2) is the box of the states that left γ (abstract trajectories, or the
    sound sets up to their exit). The result contains γ, so a retry can reuse γ's samples.
    """
    escaped = np.asarray(escaped, dtype=float)
    pad = bloat * (escaped[:, 1] - escaped[:, 0])
    return _hull(gamma, np.stack([escaped[:, 0] - pad, escaped[:, 1] + pad], axis=1)[None])


def _hull(a: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Box hull of a box (d, 2) and boxes (K, d, 2)."""
    return np.stack([np.minimum(a[:, 0], boxes[:, :, 0].min(axis=0)),
                     np.maximum(a[:, 1], boxes[:, :, 1].max(axis=0))], axis=1)


def model_fields(slope: np.ndarray, intercept: float | np.ndarray,
                 residual_bounds: Any) -> dict:
    """The model's ``slope``/``intercept``/``U`` JSON: one output a vector, a number and a
    pair; m outputs m vectors, m numbers and m pairs (the store's two forms)."""
    a = np.asarray(slope, dtype=float)
    if a.ndim == 1:
        return {"slope": [float(v) for v in a], "intercept": float(intercept),
                "U": [float(v) for v in residual_bounds]}
    return {"slope": a.tolist(), "intercept": np.asarray(intercept, dtype=float).tolist(),
            "U": np.asarray(residual_bounds, dtype=float).tolist()}


def _model(fit: LinearFit, disturbances: Any = ()) -> LinearControllerModel:
    """The linear controller model of a fit, with the plant's disturbance channels after the
    network's outputs (a = 0, b = 0, U their bounds)."""
    a = np.asarray(fit.slope, dtype=float)
    b = float(fit.intercept) if a.ndim == 1 else np.asarray(fit.intercept, dtype=float)
    u = tuple(fit.residual_bounds) if a.ndim == 1 else tuple(tuple(p) for p in fit.residual_bounds)
    return LinearControllerModel(slope=a, intercept=b, residual_bounds=u).with_channels(
        disturbances)


def process_cells(system: ClosedLoopSystem, network: NetworkEvaluator, cells: list[int],
                  options: PipelineOptions, reach_options: ReachOptions) -> list[CellResult]:
    """Run the per-cell loop for ``cells`` together (batched network calls); one result each."""
    t0 = time.perf_counter()
    grid = system.grid
    boxes = grid.boxes(cells)
    rngs = [cell_rng(options.seed, k) for k in cells]
    sim = simulate(system, network, boxes, options, rngs)
    evals = {k: sim.network_calls * len(sim.end[i]) for i, k in enumerate(cells)}
    done: dict[int, CellResult] = {}
    pending = list(range(len(cells)))
    prev_samples: dict[int, Any] = {}
    bloat = options.bloat
    escape_rule = options.gamma_growth is GammaGrowth.ESCAPE
    grown: dict[int, np.ndarray] = {}          # escape rule: each pending cell's next γ
    for attempt in range(options.max_bloat_retries + 1):
        gammas = np.stack([grown[i] if i in grown else gamma_box(boxes[i], sim.end[i], bloat)
                           for i in pending])
        fits, samples = linearize_batch(system.contract, network, gammas, options.n_regression,
                                        options.residual_scale, [rngs[i] for i in pending],
                                        [prev_samples.get(i) for i in pending],
                                        options.regression_stop)
        dist = tuple(getattr(system.contract, "disturbance_bounds", ()))
        models = [_model(fit, dist) for fit in fits]
        checks = [escapes(system.plant, m, boxes[i], fit.gamma, system.step_s,
                          np.random.default_rng([options.seed, cells[i], 1, attempt]))
                  for i, m, fit in zip(pending, models, fits)]
        # the sound reach, batched over the cells whose abstract simulations stayed in γ
        to_reach = [n for n, (left, _) in enumerate(checks) if not left]
        reached = dict(zip(to_reach, reach_step_batch(
            system.plant, [models[n] for n in to_reach], [boxes[pending[n]] for n in to_reach],
            system.step_s, reach_options, [fits[n].gamma for n in to_reach])))
        still = []
        for n, (i, fit, smp) in enumerate(zip(pending, fits, samples)):
            k = cells[i]
            prev_samples[i] = smp
            evals[k] += smp.n_new
            last = attempt == options.max_bloat_retries
            res = reached.get(n)
            if res is None:               # the sound set would leave γ too: no reach call
                ok, out_of_grid = False, boxes_leave_grid(grid, checks[n][1][None])
            else:
                ok = res.status is ReachStatus.OK
                out_of_grid = boxes_leave_grid(grid, reach_boxes(res, len(grid.shape)))
            if ok or out_of_grid or last:
                succ: list[int] = []
                if ok:
                    succ, final_leaves = successor_cells(grid, res.final_set, res.final_box,
                                                          reach_options.successors_from_set)
                    out_of_grid = out_of_grid or final_leaves
                done[i] = CellResult(
                    k=k, index=grid.index_of(k), box=boxes[i], fit=fit, bloat=bloat,
                    retries=attempt, status=CellStatus.OK if ok else CellStatus.UNRESOLVED,
                    successors=succ, leaves_grid=out_of_grid, evaluations=0, seconds=0.0,
                    reach=res, sim_end=sim.end[i], sim_cells=grid.cells_of_points(sim.end[i]),
                    time_boxes=compact_time_boxes(res.interval_boxes, res.step_s, system.step_s)
                    if ok and system.time_property is not None else None)
            else:
                still.append(i)
                if escape_rule:
                    left_box = checks[n][1] if res is None else _hull(
                        checks[n][1], reach_boxes(res, len(grid.shape)))
                    grown[i] = grow_towards(fit.gamma, left_box, options.bloat)
        pending = still
        if not pending:
            break
        if not escape_rule:
            bloat *= options.bloat_growth
    seconds = (time.perf_counter() - t0) / len(cells)
    out = []
    for i, k in enumerate(cells):
        r = done[i]
        r.evaluations, r.seconds = evals[k], seconds
        out.append(r)
    return out
