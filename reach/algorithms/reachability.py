"""Sound one-step reachability of the abstract closed loop (paper step "reach", one 1 s step).

The abstract loop of a cell: ẋ = f(x, φ), φ = a·x + b + u, u(t) ∈ U = [u_lo, u_hi] any measurable
signal. ``reach_step`` returns time-interval sets that contain every trajectory from the initial
box on each [k·r, (k+1)·r] and a final zonotope that contains every state at the horizon.

Method: conservative linearization (Althoff, Stursberg, Buss, CDC 2008; CORA ``linReach``), with
the paper's defaults r = 0.01 s, η = 4 Taylor terms, zonotope order 50. Per step from R₀:
1. linearize at w* = (x*, φ*), x* = c + f(c)·r/2 (CORA's choice, the middle of the step), u* = mid U:
   ẏ = A y + B Δu + f(w*) + L(t), y = x - x*, A = ∂f/∂x + ∂f/∂φ·aᵀ, B = ∂f/∂φ;
2. assume L(t) ∈ [L̄] and enclose the linear flow with Taylor series plus remainder
   (``taylor_enclosure``): final set e^{Ar}R₀ ⊕ T(r)(f* + mid L̄) ⊕ r·B·ΔU ⊕ boxes; time-interval
   set = box hull of R₀ and the nominal end set ⊕ correction boxes ⊕ input set;
3. bound the Lagrange remainder over that time-interval set (``abstraction_error``); if it lies
   strictly inside [L̄], accept, else enlarge [L̄] and redo (at most ``max_error_iterations``).
   The final set is then rebuilt with the computed (smaller) remainder bound;
4. Girard-reduce the final zonotope to order 50.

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
from dataclasses import dataclass, field
from enum import Enum
from fractions import Fraction

import numpy as np

from reach.algorithms.abstraction_error import lagrange_remainder
from reach.algorithms.taylor_enclosure import taylor_enclosure
from reach.sets.zonotope import Zonotope, box_radius, girard_reduce
from reach.systems.closed_loop import DifferentiablePlant
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["ReachOptions", "ReachStatus", "ReachResult", "reach_step"]

_REL = 1e-12
_TINY = 1e-300


def _check(name: str, ok: bool, allowed: str, value: object) -> None:
    """Raise the uniform option error."""
    if not ok:
        raise ValueError(f"ReachOptions.{name} must be {allowed}, got {value!r}")


@dataclass(frozen=True)
class ReachOptions:
    """Method of the one-step reachability (paper defaults)."""

    step_s: float = field(default=0.01, metadata={"help": "time step r [s] (paper: 0.01)"})
    taylor_terms: int = field(default=4, metadata={"help": "Taylor terms η (paper: 4)"})
    zonotope_order: int = field(default=50, metadata={"help": "max zonotope order (paper: 50)"})
    max_error_iterations: int = field(
        default=20, metadata={"help": "tries to find an abstraction-error bound per step"})
    error_margin: float = field(
        default=0.1, metadata={"help": "relative margin of a new error guess over the bound"})
    max_radius: float = field(
        default=1e4, metadata={"help": "a set half-width beyond this is EXPLODED"})

    def __post_init__(self) -> None:
        _check("step_s", isinstance(self.step_s, (int, float)) and 0 < self.step_s <= 10,
               "a number in (0, 10]", self.step_s)
        _check("taylor_terms", isinstance(self.taylor_terms, int) and 1 <= self.taylor_terms <= 20,
               "an integer in [1, 20]", self.taylor_terms)
        _check("zonotope_order", isinstance(self.zonotope_order, int)
               and 1 <= self.zonotope_order <= 1000, "an integer in [1, 1000]",
               self.zonotope_order)
        _check("max_error_iterations", isinstance(self.max_error_iterations, int)
               and 1 <= self.max_error_iterations <= 1000, "an integer in [1, 1000]",
               self.max_error_iterations)
        _check("error_margin", isinstance(self.error_margin, (int, float))
               and 0 < self.error_margin <= 10, "a number in (0, 10]", self.error_margin)
        _check("max_radius", isinstance(self.max_radius, (int, float))
               and 0 < self.max_radius < math.inf, "a finite number > 0", self.max_radius)


class ReachStatus(Enum):
    """How a one-step computation ended."""

    OK = "ok"
    LEFT_REGION = "left_region"
    EXPLODED = "exploded"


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


def reach_step(plant: DifferentiablePlant, model: LinearControllerModel, init_box: np.ndarray,
               horizon_s: float, options: ReachOptions,
               region: np.ndarray | None = None) -> ReachResult:
    """Sound reach sets of ẋ = f(x, a·x + b + u), u(t) ∈ U, from ``init_box`` (n, 2) over the horizon."""
    box0 = np.asarray(init_box, dtype=float)
    n = box0.shape[0]
    if box0.shape != (n, 2) or not np.all(np.isfinite(box0)) or np.any(box0[:, 0] > box0[:, 1]):
        raise ValueError(f"reach_step: init_box must be a finite (n, 2) array of [lo, hi] rows, "
                         f"got {box0.tolist()}")
    if model.n_states != n:
        raise ValueError(f"reach_step: model has {model.n_states} slopes for {n} states")
    if not (isinstance(horizon_s, (int, float)) and 0 < horizon_s < math.inf):
        raise ValueError(f"reach_step: horizon_s must be > 0, got {horizon_s!r}")
    reg = None if region is None else np.asarray(region, dtype=float)
    if reg is not None and reg.shape != (n, 2):
        raise ValueError(f"reach_step: region must have shape ({n}, 2), got {reg.shape}")
    k_steps, r = _steps(float(horizon_s), options.step_s)
    return _Run(plant, model, box0, k_steps, r, float(horizon_s), options, reg).run()


class _Run:
    """The state of one reach_step call (plain arrays; the hot loop avoids object overhead)."""

    def __init__(self, plant: DifferentiablePlant, model: LinearControllerModel, box0: np.ndarray,
                 k_steps: int, r: float, horizon_s: float, options: ReachOptions,
                 region: np.ndarray | None) -> None:
        self.plant, self.opt, self.region = plant, options, region
        self.k_steps, self.r = k_steps, r
        self.time_err = float(Fraction(r) * k_steps - Fraction(horizon_s)) * (1 + 1e-9)
        self.a = model.slope.astype(float)
        self.b = model.intercept
        u_lo, u_hi = model.residual_bounds
        self.u_mid = 0.5 * (u_lo + u_hi)
        self.u_rad = float(np.nextafter(max(u_hi - self.u_mid, self.u_mid - u_lo), np.inf))
        z0 = Zonotope.from_box(box0)
        self.c, self.g = z0.center, z0.generators
        self.n = box0.shape[0]
        self.boxes = np.empty((k_steps, self.n, 2))
        self.err_lo = np.zeros(self.n)
        self.err_hi = np.zeros(self.n)
        self.iterations = 0

    def result(self, status: ReachStatus, k_done: int, message: str = "",
               exit_step: int | None = None) -> ReachResult:
        """Pack the outcome."""
        final = Zonotope(self.c, self.g) if status is ReachStatus.OK else None
        return ReachResult(status, final, None if final is None else final.box(),
                           self.boxes[:k_done].copy(), exit_step, self.r, self.k_steps, message,
                           self.iterations)

    def run(self) -> ReachResult:
        """All steps; stop at the first that leaves the region or explodes."""
        for k in range(self.k_steps):
            msg = self.step(k, last=k == self.k_steps - 1)
            if msg:
                return self.result(ReachStatus.EXPLODED, k, f"step {k}: {msg}")
            bk = self.boxes[k]
            if not np.all(np.isfinite(bk)) or np.any(bk[:, 1] - bk[:, 0] > 2 * self.opt.max_radius):
                return self.result(ReachStatus.EXPLODED, k + 1, f"step {k}: set wider than "
                                   f"2*max_radius={2 * self.opt.max_radius}")
            reg = self.region
            if reg is not None and (np.any(bk[:, 0] < reg[:, 0]) or np.any(bk[:, 1] > reg[:, 1])):
                return self.result(ReachStatus.LEFT_REGION, k + 1,
                                   f"time-interval set {k} leaves the region", exit_step=k)
        return self.result(ReachStatus.OK, self.k_steps)

    def step(self, k: int, last: bool) -> str:
        """One conservative-linearization step from (c, g); '' on success, else why it failed."""
        plant, a, r, c, g = self.plant, self.a, self.r, self.c, self.g
        phi_c = float(a @ c) + self.b + self.u_mid
        f_c = plant.f(c[None, :], np.array([phi_c]))[0]
        xs = c + f_c * (0.5 * r)
        phis = float(a @ xs) + self.b + self.u_mid
        fs = plant.f(xs[None, :], np.array([phis]))[0]
        fx, fphi = plant.jacobian(xs, phis)
        a_mat = fx + np.outer(fphi, a)
        if not (np.all(np.isfinite(fs)) and np.all(np.isfinite(a_mat))):
            return "linearization point outside the plant's domain"
        te = taylor_enclosure(a_mat, r, self.opt.taylor_terms)
        if te is None:
            return f"‖A‖·r too large for the Taylor remainder (‖A‖ = {np.abs(a_mat).max():.3g})"
        abs_a = np.abs(a)
        abs_b = np.abs(fphi)
        # rounding of φ* = a·x* + b + u*, folded into the input radius
        u_rad = (self.u_rad + _REL * (float(abs_a @ np.abs(xs)) + abs(self.b) + abs(self.u_mid)
                                      + abs(phis)) + _TINY)
        cy = c - xs
        gy1 = te.exp @ g
        r0rad = box_radius(g)
        r1rad = box_radius(gy1)
        y0abs = np.abs(cy) + r0rad
        s0 = float(np.abs(a @ g).sum()) if g.shape[1] else 0.0
        s1 = float(np.abs(a @ gy1).sum()) if g.shape[1] else 0.0
        ac0 = float(a @ cy)
        bu = abs_b * u_rad
        hom = te.exp_rad @ y0abs
        corr_hom = te.corr_state @ y0abs
        lin_mag = 1.0 + np.abs(fs)
        abs_amat1 = np.abs(a_mat) + 1.0
        err_lo, err_hi = self.err_lo, self.err_hi
        margin = self.opt.error_margin
        for _ in range(self.opt.max_error_iterations):
            self.iterations += 1
            s_lo, s_hi, dphi_lo, dphi_hi, cy1, fin = self._sets(
                te, cy, r0rad, r1rad, s0, s1, ac0, abs_a, bu, u_rad, hom, corr_hom, fs, err_lo, err_hi)
            w_lo = np.append(xs + np.minimum(s_lo, 0.0), phis + min(dphi_lo, 0.0))
            w_hi = np.append(xs + np.maximum(s_hi, 0.0), phis + max(dphi_hi, 0.0))
            hb = plant.hessian_bounds(np.stack([w_lo, w_hi], axis=1))
            l_lo, l_hi = lagrange_remainder(hb, np.append(s_lo, dphi_lo), np.append(s_hi, dphi_hi))
            ymax = np.maximum(np.abs(s_lo), np.abs(s_hi))
            slack = _REL * (lin_mag + abs_amat1 @ ymax + (abs_b + 1.0) * u_rad) + _TINY
            l_lo, l_hi = l_lo - slack, l_hi + slack
            if not (np.all(np.isfinite(l_lo)) and np.all(np.isfinite(l_hi))):
                return "abstraction error unbounded (set outside the plant's domain)"
            if np.all(err_lo < l_lo) and np.all(l_hi < err_hi):
                break
            pad = margin * np.maximum(np.abs(l_lo), np.abs(l_hi)) + 1e-15
            err_lo, err_hi = l_lo - pad, l_hi + pad
        else:
            return (f"abstraction-error bound did not converge in "
                    f"{self.opt.max_error_iterations} iterations")
        # the time-interval box, in x coordinates (outward)
        self.boxes[k, :, 0] = np.nextafter(xs + s_lo, -np.inf)
        self.boxes[k, :, 1] = np.nextafter(xs + s_hi, np.inf)
        # next guess: the computed bound plus the margin; final set with the computed bound
        pad = margin * np.maximum(np.abs(l_lo), np.abs(l_hi)) + 1e-15
        self.err_lo, self.err_hi = l_lo - pad, l_hi + pad
        cy1, fin, fmax = self._final(te, cy, hom, abs_b, u_rad, fs, l_lo, l_hi, a_mat, ymax)
        gen_u = (fphi * (r * u_rad))[:, None]
        rnd = _REL * (np.abs(xs) + np.abs(cy1) + np.abs(te.exp) @ (y0abs + r1rad) + fin) + _TINY
        extra = fin + rnd + (fmax * self.time_err if last and self.time_err > 0 else 0.0)
        self.c = xs + cy1
        self.g = girard_reduce(np.concatenate([gy1, gen_u, np.diag(extra)], axis=1),
                               self.opt.zonotope_order)
        return ""

    def _sets(self, te, cy, r0rad, r1rad, s0, s1, ac0, abs_a, bu, u_rad, hom, corr_hom, fs,
              err_lo, err_hi):  # noqa: ANN001, ANN202 - hot internal helper
        """Time-interval box (y coords), Δφ range, nominal end center, final box terms."""
        r = self.r
        l_c = 0.5 * (err_lo + err_hi)
        l_r = np.nextafter(0.5 * (err_hi - err_lo), np.inf)
        cconst = fs + l_c
        absc = np.abs(cconst)
        cy1 = te.exp @ cy + te.integral @ cconst
        vabs = bu + l_r
        fin = hom + te.integral_rad @ absc + r * l_r + te.input_higher @ vabs
        ti = fin + corr_hom + te.corr_input @ absc + r * bu
        mag = np.abs(cy) + np.abs(cy1) + r0rad + r1rad + ti
        ti = ti + _REL * mag + _TINY
        s_lo = np.minimum(cy - r0rad, cy1 - r1rad) - ti
        s_hi = np.maximum(cy + r0rad, cy1 + r1rad) + ti
        ac1 = float(self.a @ cy1)
        ext = float(abs_a @ ti) + u_rad + _REL * (float(abs_a @ mag) + s0 + s1)
        dphi_lo = min(ac0 - s0, ac1 - s1) - ext
        dphi_hi = max(ac0 + s0, ac1 + s1) + ext
        return s_lo, s_hi, dphi_lo, dphi_hi, cy1, fin

    def _final(self, te, cy, hom, abs_b, u_rad, fs, l_lo, l_hi, a_mat, ymax):  # noqa: ANN001, ANN202
        """End-of-step center (y coords), box terms, and a bound of |f| over the step."""
        r = self.r
        l_c = 0.5 * (l_lo + l_hi)
        l_r = np.nextafter(0.5 * (l_hi - l_lo), np.inf)
        cconst = fs + l_c
        absc = np.abs(cconst)
        cy1 = te.exp @ cy + te.integral @ cconst
        fin = hom + te.integral_rad @ absc + r * l_r + te.input_higher @ (abs_b * u_rad + l_r)
        fmax = np.abs(fs) + np.abs(a_mat) @ ymax + abs_b * u_rad + np.maximum(np.abs(l_lo),
                                                                              np.abs(l_hi))
        return cy1, fin, fmax
