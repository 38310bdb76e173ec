"""Sound one-step reachability of the abstract closed loop (paper step "reach", one 1 s step).

The abstract loop of a cell: ẋ = f(x, φ), φ = a·x + b + u, u(t) ∈ U = [u_lo, u_hi] any measurable
signal; with m control channels, φ_l = a_l·x + b_l + u_l, u_l(t) ∈ U_l for each l (U a box in ℝ^m). ``reach_step`` returns time-interval sets that contain every trajectory from the initial
box on each [k·r, (k+1)·r] and a final zonotope that contains every state at the horizon.

Method: conservative linearization (Althoff, Stursberg, Buss, CDC 2008; CORA ``linReach``), with
the paper's defaults r = 0.01 s, η = 4 Taylor terms, zonotope order 50. Per step from R₀:
1. linearize at w* = (x*, φ*), x* = c + f(c)·r/2 (CORA's choice, the middle of the step), u* = mid U:
   ẏ = A y + B Δu + f(w*) + L(t), y = x - x*, A = ∂f/∂x + ∂f/∂φ·a (a the m×n slopes),
   B = ∂f/∂φ (n×m);
2. assume L(t) ∈ [L̄] and enclose the linear flow with Taylor series plus remainder
   (``taylor_enclosure``): final set e^{Ar}R₀ ⊕ T(r)(f* + mid L̄) ⊕ r·B·ΔU ⊕ boxes (r·B·ΔU is the
   zonotope of the m generators r·rad(U_l)·B_l, one per channel); time-interval
   set = box hull of R₀ and the nominal end set ⊕ correction boxes ⊕ input set;
3. bound the Lagrange remainder over that time-interval set (``abstraction_error``); if it lies
   strictly inside [L̄], accept, else enlarge [L̄] and redo (at most ``max_error_iterations``).
   The final set is then rebuilt with the computed (smaller) remainder bound;
4. Girard-reduce the final zonotope (when it passes order 50, down to 90 % of that, so the sort
   runs every few steps; the order never exceeds 50).

Choices that make it tight for this problem class (still CORA's method): the remainder is taken
in w = (x, φ), where TaxiNet's Hessian is diagonal, and the range of Δφ = a·Δx + Δu comes from the
zonotope's support function in each direction a_l, not from the box; squares are taken as squares, so
the remainder bound is one-sided where the curvature has one sign; the time-interval box is the
exact box hull of R₀ and the end set (the box of a convex hull is the hull of the boxes) plus the
correction terms, so no convex-hull generators are created. Measured on TaxiNet cells, the final
box is within a few percent of the box of 10,000 simulated end states
(``perf/bench_reach_tightness.py``), so a different validated method (Taylor models,
higher-order linearization) would gain little.

Why sound:
- step 3 is the standard fixpoint argument, made rigorous by the strict inclusion: let τ be the
  last time a trajectory is inside the computed time-interval set S. Up to τ its error is in
  L(S) ⊂ int [L̄], by continuity a little beyond too, so it is a solution of the linear system with
  error in [L̄], whose reach set is inside S up to r: τ = r. Its error then lies in L(S), so the
  final set built with L(S) contains it.
- the linear enclosures are the Taylor/remainder bounds of ``taylor_enclosure``; a time-varying
  input is covered because 0 ∈ V makes the input reach set grow with t.
- float64: every computed center, generator product and box end gets a rounding box of 1e-12
  times the magnitudes involved (a few hundred flops at most, each of relative error 2^-53, so the
  true accumulated error is below 1e-14 of those magnitudes); the linearization's own rounding
  (f*, A, B, φ*) goes into the error bound the same way; box hulls are rounded outward
  (``reach.sets``). The time step r = T/K is rounded so that K·r ≥ T in exact arithmetic, and the
  final set is widened by (K·r - T)·max|f| over the last step (usually 0 or 1e-17 s).
- a set whose remainder iteration fails, whose Taylor tail bound does not apply, that is not
  finite or whose half-width passes ``max_radius`` ends the computation with EXPLODED.

Glossary: residual_bounds = U, region = γ (``gamma_box`` in the pipeline), r = step_s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from reach.engine.reach_step.conservative_linearization import LinearizationRun
from reach.base.verdicts import ReachStatus
from reach.engine.reach_step.conservative_linearization_batch import BatchRun
from reach.base.reach_options import ReachOptions
from reach.sets.zonotope import Zonotope
from reach.systems.plant import BatchDifferentiablePlant, DifferentiablePlant
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["ReachOptions", "ReachStatus", "ReachResult", "reach_step", "reach_step_batch"]

_MAX_GENERATORS = 4000


@dataclass(frozen=True, eq=False)
class ReachResult:
    """Outcome of ``reach_step``.

    ``interval_boxes[k]`` (outward box of the time-interval set) covers t ∈ [k·step_s,
    (k+1)·step_s]; only the computed steps are present (for LEFT_REGION the last one is the box
    that left the region). ``final_set``/``final_box`` are the set at the horizon and are None
    unless ``status`` is OK: a partial set is never mistaken for the one-step set.
    """

    status: ReachStatus
    final_set: Zonotope | None
    final_box: np.ndarray | None
    interval_boxes: np.ndarray
    first_exit_step: int | None
    step_s: float
    n_steps: int
    message: str = ""
    error_iterations: int = 0

    @property
    def ok(self) -> bool:
        """True if the horizon was reached inside the region."""
        return self.status is ReachStatus.OK


def _steps(horizon_s: float, step_s: float) -> tuple[int, float]:
    """K steps of length r ≤ step_s with K·r ≥ horizon in exact arithmetic."""
    k = max(1, math.ceil(horizon_s / step_s - 1e-9))
    r = horizon_s / k
    while Fraction(r) * k < Fraction(horizon_s):
        r = float(np.nextafter(r, np.inf))
    return k, r


def _validate(plant: DifferentiablePlant, model: LinearControllerModel, init_box: np.ndarray, horizon_s: float,
              options: ReachOptions, region: np.ndarray | None) -> tuple[np.ndarray,
                                                                           np.ndarray | None]:
    """Checked float arrays (box, region); ValueError naming the bad argument."""
    box0 = np.asarray(init_box, dtype=float)
    n = box0.shape[0] if box0.ndim == 2 else -1
    if box0.shape != (n, 2) or not np.all(np.isfinite(box0)) or np.any(box0[:, 0] > box0[:, 1]):
        raise ValueError(f"reach_step: init_box must be a finite (n, 2) array of [lo, hi] rows, "
                         f"got {box0.tolist()}")
    if model.n_states != n:
        raise ValueError(f"reach_step: model has {model.n_states} slopes for {n} states")
    m_plant = getattr(plant, "n_controls", model.n_outputs)
    if model.n_outputs != m_plant:
        raise ValueError(f"reach_step: model has {model.n_outputs} control channels, the plant "
                         f"{m_plant}")
    if not (isinstance(horizon_s, (int, float)) and 0 < horizon_s < math.inf):
        raise ValueError(f"reach_step: horizon_s must be > 0, got {horizon_s!r}")
    reg = None if region is None else np.asarray(region, dtype=float)
    if reg is not None and reg.shape != (n, 2):
        raise ValueError(f"reach_step: region must have shape ({n}, 2), got {reg.shape}")
    if options.zonotope_order * n > _MAX_GENERATORS:
        raise ValueError(f"reach_step: zonotope_order·n = {options.zonotope_order * n} exceeds "
                         f"{_MAX_GENERATORS} (the rounding margins assume fewer generators)")
    return box0, reg


def reach_step(plant: DifferentiablePlant, model: LinearControllerModel, init_box: np.ndarray,
               horizon_s: float, options: ReachOptions,
               region: np.ndarray | None = None,
               init_set: Zonotope | None = None) -> ReachResult:
    """Sound reach sets of ẋ = f(x, a·x + b + u), u(t) ∈ U, from ``init_box`` (n, 2) over the horizon.

    ``init_set`` (a zonotope, e.g. the final set of an earlier step) replaces the box as the
    initial set when given (``init_box`` is then ignored: its box is used for the checks); the
    method is the same, it only starts from those generators instead of the box's."""
    if init_set is not None:
        init_box = init_set.box()
    box0, reg = _validate(plant, model, init_box, horizon_s, options, region)
    k_steps, r = _steps(float(horizon_s), options.step_s)
    run = LinearizationRun(plant, model, box0, k_steps, r, float(horizon_s), options, reg,
                           init_set)
    status, k_done, message = run.run()
    final = Zonotope(np.array(run.c), run.g) if status is ReachStatus.OK else None
    return ReachResult(status, final, None if final is None else final.box(),
                       run.boxes[:k_done].copy(), run.exit_step, r, k_steps, message,
                       run.iterations)


def reach_step_batch(plant: BatchDifferentiablePlant, models: list[LinearControllerModel],
                     init_boxes: list[np.ndarray] | np.ndarray, horizon_s: float,
                     options: ReachOptions, regions: list[np.ndarray | None] | np.ndarray | None
                     = None) -> list[ReachResult]:
    """``reach_step`` for many cells at once (same sets, one numpy call per step for all cells).

    ``regions`` is None or one region per cell (a None entry means no region for that cell).
    """
    if len(models) != len(init_boxes) or (regions is not None and len(regions) != len(models)):
        raise ValueError(f"reach_step_batch: {len(models)} models, {len(init_boxes)} boxes"
                         + ("" if regions is None else f", {len(regions)} regions"))
    if not models:
        return []
    checked = [_validate(plant, m, b, horizon_s, options,
                         None if regions is None else regions[i])
               for i, (m, b) in enumerate(zip(models, init_boxes))]
    boxes = np.stack([b for b, _ in checked])
    if len({b.shape for b, _ in checked}) != 1:
        raise ValueError("reach_step_batch: all init_boxes must have the same shape")
    regs = None
    if regions is not None:
        big = np.array([-np.inf, np.inf])
        regs = np.stack([np.broadcast_to(big, b.shape) if r is None else r for b, r in checked])
    k_steps, r = _steps(float(horizon_s), options.step_s)
    u = np.array([m.bounds for m in models], dtype=float)          # (B, m, 2)
    run = BatchRun(plant, np.stack([m.slopes for m in models]).astype(float),
                   np.stack([m.intercepts for m in models]), u[:, :, 0], u[:, :, 1], boxes,
                   k_steps, r, float(horizon_s), options, regs)
    run.run()
    out = []
    for i in range(len(models)):
        ok = run.status[i] is ReachStatus.OK
        final = Zonotope(run.c[i], run.g[i]) if ok else None
        out.append(ReachResult(run.status[i], final, None if final is None else final.box(),
                               run.boxes[i, :run.k_done[i]].copy(), run.exit_step[i], r, k_steps,
                               run.messages[i], int(run.iterations[i])))
    return out
