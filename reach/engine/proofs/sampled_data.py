"""Sampled-data guarantees: the ∞ Hz proof of a cell extended to every sampling period ≤ H.

The controller is read at instants t_k with 0 < t_{k+1} − t_k ≤ H (any jitter, aperiodic, any
rate above 1/H), each output NN(s(t_k), z_k) (latents z_k drawn anew at each sample, anywhere in
their box) is held and applied after a delay d_k ≤ D, in order. So at every time t the applied
control is the output of a sample t_k with 0 ≤ t − t_k ≤ H + D =: λ (the *lag*).

Glossary: lag = λ = H + D [s]; speed = a sound interval [v_lo, v_hi] of ṡ per state; hold =
the term a·(s(t_k) − s(t)); past region = where s(t_k) can be at a graph step's start.

**The per-cell argument.** A certified cell c holds a proven model over its region γ: for every
s ∈ γ and every latent z, NN(s, z) = a·s + b + u with u ∈ U. Write the applied control as

    φ(t) = NN(s(t_k), z_k) = a·s(t) + b + u_k + a·(s(t_k) − s(t)),   u_k ∈ U   if s(t_k) ∈ γ.

If |ṡ| lies in the speed interval V along [t_k, t], then s(t_k) − s(t) = −∫ṡ lies in
hull(0, −λ·V) per state (an integral over a length τ ∈ [0, λ] of values in V lies in τ·V), so
the hold term lies in the interval h = Σ_i a_i·hull(0, −λ·V_i), and the true loop is a solution
of the abstract loop ẋ = f(x, a·x + b + u), u(t) ∈ U_λ := U + h (rounded outward). The reach
engine's sets of that loop (:func:`reach.engine.reach_step.reachability.reach_step_batch`, region
γ) contain the trajectory as long as both premises hold, and they are inside γ; the usual
first-exit argument closes the circle (the first time a premise failed, the state would have to
be outside a set inside γ).

Premises, and how each is discharged:

1. *s(t_k) ∈ γ for every sample in use.* A sample taken during the step lies in the step's
   time-interval set at t_k, inside γ. A sample taken before the step's start t0 (at most λ
   before it) lies in the **past region** box(c) + hull(0, −λ·V_past): so the cell is certified
   at this λ only if that region lies inside γ. When it does not, or the reach set with U_λ
   leaves γ, γ may grow (hull of γ, the past region and the escaping sets, widened) with U
   **proven again** over the larger γ for the same a, b by the caller's prover (the run's sound
   cell bounds); a grown γ changes that cell's V_own, so every V_past is recomputed and every
   cell tried again, in rounds, until no γ changes (the last round grows nothing). Without a
   proof the cell is not certified at this λ (``past_outside_gamma``, ``left_gamma_with_hold``).
2. *the speed bound along the path.* During c's step the state is in γ and the applied control
   is NN at a sample state in γ, so it lies in Φ = hull(a·γ + b) + U (a proven range; U, not
   U_λ: the applied value *is* the network's); V_own = f(γ, Φ) bounded soundly
   (:func:`speed_bounds`). Before t0 the path was in the previous graph step, of a cell c'
   whose step ended in box(c), so γ_{c'} meets box(c) and the path had speed in V_own(c');
   V_past(c) = hull of V_own over every proven cell whose region meets box(c) (c itself among
   them: γ_c ⊇ box(c)). The hold term takes V = V_past (⊇ V_own(c)). This needs λ ≤ one graph
   step (the window never reaches two steps back): a larger λ is refused.
3. *the start.* At time 0 the value being applied came from a sample within the last λ whose
   path moved at speeds in V_past(c_0) (the loop ran before in the grid's proven cells, or the
   first sample is at 0 with D = 0, where the past region is the cell itself). This is the
   only assumption beyond the loop's own; at later graph steps premise 2 holds by induction
   over the steps of a path of certified cells.

Then the successors of c are the cells the final set meets, exactly as at ∞ Hz, and P1/P2 on
the graph of the cells certified at λ are sound for every sampling with gaps ≤ H and delays ≤ D.
For the same reason the step's time-interval sets with U_λ contain the sampled loop's state
over each sub-interval of the step; a system with a time-window property keeps their boxes per
certified cell (``time_boxes``), which the window check reads as it reads the ∞ Hz ones
(:mod:`reach.graph.time_property`, forward from the initial set at time 0 where premise 3 is
the first sample at 0, D = 0, or a past inside the proven cells).
With λ = 0 nothing is added (U_0 = U, the past region is the cell): the ∞ Hz proof itself, which
the callers use unchanged (same store, same P1).

Why the speed bound is sound (:func:`speed_bounds`): Taylor's theorem with the Lagrange
remainder in w = (x, φ) at the box centre m: f_i(w) = f_i(m) + ∇f_i(m)·(w − m) + ½ (w − m)ᵀ
H_i(ξ) (w − m), ξ in the box, with the plant's sound Hessian bounds
(``DifferentiablePlant.hessian_bounds``) for H_i; every bound is widened by a relative 1e-9 and
an absolute 1e-12 (a few dozen float operations and libm calls of a few ulps each: far below).
Infinite Hessian bounds (|φ| near 90° for TaxiNet) give an infinite speed: not certified.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from enum import Enum
from typing import Callable, Sequence

import numpy as np

from checker.errors import InputError
from reach.base.reach_options import ReachOptions
from reach.base.verdicts import ReachStatus
from reach.engine.reach_step.reachability import reach_step_batch
from reach.engine.reach_step.successors import successor_cells
from reach.graph.time_property import compact_time_boxes
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["SampledDataOptions", "SampledStatus", "SampledCell", "ProvenCell", "speed_bounds",
           "hold_interval", "lag_box", "past_speeds", "sampled_cells"]

_REL, _ABS = 1e-9, 1e-12


@dataclass(frozen=True)
class SampledDataOptions:
    """One sampled-data question: gaps between samples ≤ ``max_period_s``, delay ≤ ``delay_s``."""

    max_period_s: float = field(default=0.0, metadata={
        "help": "largest gap between two controller samples [s] (any jitter below it)"})
    delay_s: float = field(default=0.0, metadata={
        "help": "largest delay from a sample to its output being applied [s]"})

    def __post_init__(self) -> None:
        for name, flag in (("max_period_s", "--max-period"), ("delay_s", "--delay")):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a finite number >= 0, got {v!r}", where=flag,
                                 fix="e.g. 0.05 (seconds)")

    @property
    def lag_s(self) -> float:
        """λ = H + D: how old the applied control's sample can be."""
        return float(self.max_period_s) + float(self.delay_s)

    @property
    def tag(self) -> str:
        """The key of this question's records (``H=0.05,D=0``)."""
        return f"H={self.max_period_s:g},D={self.delay_s:g}"

    def to_dict(self) -> dict:
        """Plain dict (for the pass hash)."""
        return {f.name: float(getattr(self, f.name)) for f in fields(self)}


class SampledStatus(str, Enum):
    """How one cell ends at one lag."""

    CERTIFIED = "certified"
    PAST_OUTSIDE_GAMMA = "past_outside_gamma"      # premise 1 fails at the step's start
    LEFT_GAMMA = "left_gamma_with_hold"            # the reach set with U_λ leaves γ
    UNBOUNDED_SPEED = "unbounded_speed"            # no finite speed bound (plant undefined)


@dataclass(frozen=True)
class ProvenCell:
    """A cell's ∞ Hz proof: its box, region γ, model a·s + b and proven U."""

    k: int
    box: np.ndarray
    gamma: np.ndarray
    slope: np.ndarray
    intercept: float
    residual_bounds: tuple[float, float]


@dataclass
class SampledCell:
    """The outcome of one cell at one lag (``to_record`` is what the store keeps)."""

    k: int
    status: SampledStatus
    hold: tuple[float, float]
    residual_bounds: tuple[float, float] | None
    successors: list[int]
    leaves_grid: bool
    past_box: list | None = None
    gamma: list | None = None                 # the region of this proof (grown, or the ∞ Hz one)
    proven_u: list | None = None              # U proven over it (U_λ = this + hold)
    time_boxes: dict | None = None            # the step's sets with U_λ per sub-interval
                                              # (``compact_time_boxes``; a system with a
                                              # time-window property, a certified cell only)

    def to_record(self) -> dict:
        """JSON-ready fields."""
        return {"status": self.status.value, "hold": list(self.hold),
                "U": None if self.residual_bounds is None else list(self.residual_bounds),
                "successors": list(self.successors), "leaves_grid": bool(self.leaves_grid),
                "past_box": self.past_box, "gamma": self.gamma, "proven_U": self.proven_u,
                "time_boxes": self.time_boxes}


def _widen(lo: float, hi: float) -> tuple[float, float]:
    return (lo - _REL * abs(lo) - _ABS, hi + _REL * abs(hi) + _ABS)


def control_range(cell: ProvenCell, box: np.ndarray) -> tuple[float, float]:
    """Outward hull of a·s + b + U over s ∈ box: every value the network takes there."""
    a = np.asarray(cell.slope, dtype=float)
    lo = float(np.sum(np.minimum(a * box[:, 0], a * box[:, 1]))) + cell.intercept
    hi = float(np.sum(np.maximum(a * box[:, 0], a * box[:, 1]))) + cell.intercept
    return _widen(lo + cell.residual_bounds[0], hi + cell.residual_bounds[1])


def speed_bounds(plant, state_box: np.ndarray, phi_range) -> np.ndarray:
    """Sound (n, 2) bounds of ṡ = f(s, φ) over s ∈ state_box, φ ∈ phi_range (module docstring);
    ``phi_range`` (lo, hi) for one control channel, or one pair per channel."""
    box = np.asarray(state_box, dtype=float)
    n = box.shape[0]
    ranges = np.asarray(phi_range, dtype=float).reshape(-1, 2)
    w_lo = np.append(box[:, 0], ranges[:, 0])
    w_hi = np.append(box[:, 1], ranges[:, 1])
    if not (np.all(np.isfinite(w_lo)) and np.all(np.isfinite(w_hi))):
        return np.tile([-np.inf, np.inf], (n, 1))
    m = 0.5 * (w_lo + w_hi)
    r = np.maximum(w_hi - m, m - w_lo)
    f, fx, fphi = plant.value_and_jacobian(list(m[:n]), [float(v) for v in m[n:]])
    jac = np.concatenate([np.asarray(fx, dtype=float),
                          np.asarray(fphi, dtype=float).reshape(n, -1)], axis=1)
    f = np.asarray(f, dtype=float)
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(jac))):
        return np.tile([-np.inf, np.inf], (n, 1))
    second = np.zeros(n)
    for i, j, k, lo, hi in plant.hessian_bounds(list(w_lo), list(w_hi)):
        mag = max(abs(lo), abs(hi))
        second[i] += (0.5 if j == k else 1.0) * mag * r[j] * r[k]   # j < k: H_jk and H_kj
    spread = np.abs(jac) @ r + second
    out = np.empty((n, 2))
    for i in range(n):
        lo, hi = _widen(f[i] - spread[i], f[i] + spread[i])
        out[i] = (lo, hi) if math.isfinite(lo) and math.isfinite(hi) else (-np.inf, np.inf)
    return out


def lag_box(speed: np.ndarray, lag_s: float) -> np.ndarray:
    """Outward (n, 2) hull of s(t_k) − s(t) = −∫ṡ over a window of length ≤ lag: hull(0, −λ·V)."""
    v = np.asarray(speed, dtype=float)
    lo = np.minimum(0.0, -lag_s * v[:, 1])
    hi = np.maximum(0.0, -lag_s * v[:, 0])
    return np.stack([lo - _REL * np.abs(lo), hi + _REL * np.abs(hi)], axis=1)


def hold_interval(slope: np.ndarray, speed: np.ndarray, lag_s: float) -> tuple[float, float]:
    """Outward interval of the hold term a·(s(t_k) − s(t)): Σ_i a_i·hull(0, −λ·V_i)."""
    if lag_s == 0.0:
        return (0.0, 0.0)
    d = lag_box(speed, lag_s)
    a = np.asarray(slope, dtype=float)
    with np.errstate(invalid="ignore"):
        lo = float(np.sum(np.minimum(a * d[:, 0], a * d[:, 1])))
        hi = float(np.sum(np.maximum(a * d[:, 0], a * d[:, 1])))
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return (-math.inf, math.inf)
    return _widen(lo, hi)


def own_speed(plant, cell: ProvenCell) -> np.ndarray:
    """V_own: the speed over γ with the control in its proven range there (premise 2)."""
    return speed_bounds(plant, cell.gamma, control_range(cell, cell.gamma))


def past_speeds(cells: Sequence[ProvenCell], speeds: dict[int, np.ndarray]
                ) -> dict[int, np.ndarray]:
    """V_past per cell: hull of V_own over every proven cell whose γ meets the cell's box."""
    out = {}
    gam = np.stack([c.gamma for c in cells]) if cells else np.zeros((0, 0, 2))
    keys = [c.k for c in cells]
    for c in cells:
        meets = np.all((gam[:, :, 0] <= c.box[:, 1]) & (gam[:, :, 1] >= c.box[:, 0]), axis=1)
        vs = np.stack([speeds[keys[i]] for i in np.nonzero(meets)[0]])
        out[c.k] = np.stack([vs[:, :, 0].min(axis=0), vs[:, :, 1].max(axis=0)], axis=1)
    return out


def _inside(inner: np.ndarray, outer: np.ndarray) -> bool:
    return bool(np.all(inner[:, 0] >= outer[:, 0]) and np.all(inner[:, 1] <= outer[:, 1]))


def _leaves(system: ClosedLoopSystem, boxes: np.ndarray) -> bool:
    g = system.grid
    b = np.asarray(boxes, dtype=float).reshape(-1, len(g.shape), 2)
    return bool(b.size and (np.any(b[:, :, 0] < np.array(g.low))
                            or np.any(b[:, :, 1] > np.array(g.high))))


def _attempt(system: ClosedLoopSystem, todo: list[ProvenCell], v_past: dict[int, np.ndarray],
             lag: float, reach_options: ReachOptions
             ) -> list[tuple[SampledCell, np.ndarray | None]]:
    """Each cell at this lag with its current region: (outcome, box of what left γ or None)."""
    out: dict[int, tuple[SampledCell, np.ndarray | None]] = {}
    go: list[tuple[ProvenCell, LinearControllerModel]] = []
    for c in todo:
        v = v_past[c.k]
        if not np.all(np.isfinite(v)):
            out[c.k] = (SampledCell(c.k, SampledStatus.UNBOUNDED_SPEED, (-math.inf, math.inf),
                                    None, [], True), None)
            continue
        hold = hold_interval(c.slope, v, lag)
        past = np.asarray(c.box, dtype=float) + lag_box(v, lag)
        rec = SampledCell(c.k, SampledStatus.CERTIFIED, hold, None, [], False, past.tolist(),
                          c.gamma.tolist(), list(c.residual_bounds))
        if not _inside(past, c.gamma):
            rec.status, rec.leaves_grid = SampledStatus.PAST_OUTSIDE_GAMMA, True
            out[c.k] = (rec, past)
            continue
        rec.residual_bounds = (float(np.nextafter(c.residual_bounds[0] + hold[0], -np.inf)),
                               float(np.nextafter(c.residual_bounds[1] + hold[1], np.inf)))
        out[c.k] = (rec, None)
        go.append((c, LinearControllerModel(c.slope, c.intercept, rec.residual_bounds)))
    if go:
        results = reach_step_batch(system.plant, [m for _, m in go],
                                   [np.asarray(c.box, dtype=float) for c, _ in go],
                                   system.step_s, reach_options, [c.gamma for c, _ in go])
        for (c, _), rr in zip(go, results):
            rec = out[c.k][0]
            boxes = np.asarray(rr.interval_boxes, dtype=float)
            if rr.status is not ReachStatus.OK:
                rec.status, rec.leaves_grid = SampledStatus.LEFT_GAMMA, True
                esc = None if not len(boxes) else np.stack(
                    [boxes[:, :, 0].min(axis=0), boxes[:, :, 1].max(axis=0)], axis=1)
                out[c.k] = (rec, esc)
                continue
            succ, final_leaves = successor_cells(system.grid, rr.final_set, rr.final_box,
                                                  reach_options.successors_from_set)
            rec.successors = [int(s) for s in succ]
            rec.leaves_grid = bool(final_leaves) or _leaves(system, boxes)
            if system.time_property is not None:       # what the window check reads
                rec.time_boxes = compact_time_boxes(boxes, rr.step_s, system.step_s)
    return [out[c.k] for c in todo]


ProveU = Callable[[np.ndarray, np.ndarray, float], "tuple[float, float] | None"]


def sampled_cells(system: ClosedLoopSystem, cells: Sequence[ProvenCell],
                  options: SampledDataOptions, reach_options: ReachOptions,
                  prove_u: ProveU | None = None, gamma_retries: int = 0, bloat: float = 0.2,
                  max_rounds: int = 6) -> list[SampledCell]:
    """Every cell's outcome at the lag of ``options`` (λ > 0), consistent with one V_past.

    With ``prove_u`` (a sound U over a region for a fixed a, b; e.g. from the run's cell
    bounds), a cell whose past region or reach set leaves γ gets a larger γ (the hull of γ, the
    past region and the escaping sets widened by ``bloat``, clipped to the grid) and U proven
    there, at most ``gamma_retries`` times per round. A grown γ changes that cell's own speed,
    so V_past is recomputed from every cell's current region and all cells are tried again, in
    rounds until no region changes (the last round grows nothing): the result is then the
    argument's for one set of regions and one V_past."""
    lag = options.lag_s
    if not 0.0 < lag <= system.step_s:
        raise InputError(f"max period + delay = {lag:g} s must be in (0, {system.step_s:g}] s "
                         "(one graph step)", where="--max-period/--delay",
                         fix=f"give periods and a delay summing to at most {system.step_s:g} s")
    state = {c.k: c for c in cells}
    final: dict[int, SampledCell] = {}
    for rnd in range(max_rounds):
        grow = prove_u is not None and gamma_retries > 0 and rnd < max_rounds - 1
        speeds = {k: own_speed(system.plant, c) for k, c in state.items()}
        v_past = past_speeds(list(state.values()), speeds)
        changed = False
        todo = list(state.values())
        for attempt in range(gamma_retries + 1 if grow else 1):
            again = []
            for c, (rec, esc) in zip(todo, _attempt(system, todo, v_past, lag, reach_options)):
                final[c.k] = rec
                if rec.status is SampledStatus.CERTIFIED or not grow or esc is None \
                        or attempt == gamma_retries:
                    continue
                bigger = _grown(system, c, esc, bloat, prove_u)
                if bigger is not None:
                    state[c.k] = bigger
                    again.append(bigger)
                    changed = True
            todo = again
            if not todo:
                break
        if not changed:
            break
    return [final[c.k] for c in cells]


def _grown(system: ClosedLoopSystem, c: ProvenCell, escaped: np.ndarray, bloat: float,
           prove_u: ProveU) -> ProvenCell | None:
    """The cell with γ grown towards ``escaped`` and U proven there (None: no proof)."""
    from reach.engine.cell_step import grow_towards
    from reach.engine.proofs.bounded_u import clip_to_grid

    gamma = clip_to_grid(system.grid, grow_towards(c.gamma, escaped, bloat))
    if np.array_equal(gamma, c.gamma):
        return None
    u = prove_u(gamma, c.slope, c.intercept)
    if u is None:
        return None
    return ProvenCell(c.k, c.box, gamma, c.slope, c.intercept, (float(u[0]), float(u[1])))
