"""One link of a set chain: from a reach set R over one time step, with a linear model of the
network proven over a region that follows R.

The cell graph starts every step from a whole grid cell, so each step wraps the reach set into
cells (it grows by up to a cell per step). A *set chain* starts from the initial set itself
and carries the reach set (a zonotope) from link to link; the network is replaced, per link,
by a linear model proven over a region γ that covers where the loop goes during that link.
Two forms of the controller:

**continuous** (the controller acts at every instant): over the link [t, t + Δ]

1. simulate the loop with the network from points of R (its center, vertices and random
   points), γ = hull(box(R), all simulated states) widened by ``bloat`` × width per side;
2. fit φ_j ≈ a_j·s + b_j by least squares over γ (uniform samples, corners included), U_j =
   sampled residual range × ``residual_scale``;
3. reach ẋ = f(x, a·x + b + u), u(t) ∈ U, from R over Δ with region γ (``reach_step``,
   ``init_set``): a set that leaves γ grows the bloat ×``bloat_growth`` and the link is redone
   (at most ``bloat_retries`` times);
4. prove every U_j over γ with the checker's re-bloat (``prove_region_u``); a U that had to
   grow redoes step 3 with the proven U (which must stay inside γ as well).

Why sound: U_j holds for every state of γ (the checker's HOLDS, float32 inference included),
so while a trajectory of the network loop is in γ its control is a·x + b + u with u ∈ U, i.e.
it is a trajectory of the abstract loop, whose reach sets from R stay inside γ: by the
first-exit argument the trajectory never leaves γ during the link and lies in the computed
time-interval sets; at t + Δ it lies in the final set, the next link's R.

**held** (sampled at the period T and held, the ARCH-COMP semantics): a link is one period.
At its start the network reads x ∈ R and its output stays φ = N(x) over the period. With a fit
φ_j ≈ a_j·x + b_j proven over box(R) (U_j over the box only: the network is read at the sample
instant, nowhere else), the held output is φ = a·x₀ + b + u₀, u₀ ∈ U, a *constant* over the
period. The engine reaches the augmented plant z = (x, φ), ẋ = f(x, φ), φ̇ = 0 from
Z = {(x, a·x + b + u): x ∈ R, u ∈ U} (a zonotope: the linear map of R's generators, plus one
generator per U_j and a box covering the float rounding of that map). The final set's first n
rows are the next R (a projection of a zonotope is exact). The plant's disturbances (the
unicycle's w) stay time-varying engine channels, as in the fixed-frequency cells.

Glossary: R = ``start``, Δ = ``link_s``, γ = ``gamma``, U = ``residual_bounds``.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from reach.base.verdicts import ReachStatus
from reach.engine.abstraction.linearize import gamma_box, linearize_batch
from reach.engine.proofs.verified_step import VerifyPassOptions, prove_region_u
from reach.engine.reach_step.reachability import ReachOptions, ReachResult, reach_step
from reach.graph.falsify import simulate_loop
from reach.sets.zonotope import Zonotope, rounding_box_of_map
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.expression_plant import ExpressionPlant
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["LinkOptions", "LinkResult", "continuous_link", "held_link", "held_plant",
           "split_zonotope", "sample_zonotope"]

_U = 2.0 ** -53
# a side the checker cannot decide in its (short) budget gets U widened ×1.2 and is asked again:
# a tight sampled U is often right at the network's extreme, where the proof is the costliest
_PROOF = VerifyPassOptions(undecided_retries=4)


@dataclass(frozen=True)
class LinkOptions:
    """How one link picks γ, fits the model and proves U."""

    n_sims: int = 96                 # simulations from points of R (continuous links)
    sim_step_s: float = 0.01         # their RK4 step (divides the link)
    bloat: float = 0.1               # γ widened by this × width per side (the paper's bf is
                                     # 0.2; TORA at 0.3: γ and U grow, the sets 2.7 wide by
                                     # t = 7 s; at 0.1 a link is often redone with a grown γ,
                                     # which costs a fit and a reach step, not a proof)
    bloat_growth: float = 1.5        # × after a set leaves γ (the paper's 1.5)
    bloat_retries: int = 4
    n_regression: int = 1000         # fit samples over γ
    residual_scale: float = 1.5      # U = sampled residual range × this (the paper: 1.1; a
                                     # wider U is proven at once, a tight one costs the checker
                                     # seconds: TORA's links 4.7 s at 1.6 against 22 s at 1.1)
    checker_timeout_s: float = 3.0   # per side of each U_j (then U widened: an easier query)
    min_u_halfwidth: float = 0.005   # U_j at least ± this around its middle: a U narrower than
                                     # the checker's float32 margin is never proven (unicycle:
                                     # sampled U 1e-3 wide times out at 20 s a side, 2e-2 holds)
    seed: int = 0

    def to_dict(self) -> dict:
        """Plain JSON (the chain's options)."""
        return dict(vars(self))


@dataclass
class LinkResult:
    """What one link computed; ``ok`` only when every step of it is proven."""

    ok: bool
    reason: str
    start: Zonotope
    t0: float
    link_s: float
    gamma: np.ndarray | None = None
    slope: np.ndarray | None = None
    intercept: np.ndarray | None = None
    sampled_u: list | None = None
    proven_u: list | None = None
    reach: ReachResult | None = None
    final: Zonotope | None = None
    bloat: float = 0.0
    retries: int = 0
    checker_rounds: list = field(default_factory=list)
    seconds: float = 0.0
    sim_states: np.ndarray | None = field(default=None, repr=False)
    worst_state: int | None = None   # the state whose bound the link's sets break, if any

    def boxes(self, n: int) -> np.ndarray:
        """The time-interval boxes of the state (K, n, 2) (the first n rows when augmented)."""
        return np.asarray(self.reach.interval_boxes, dtype=float)[:, :n]

    def record(self) -> dict:
        """JSON of the link (the chain's file): enough to audit it and to resume after it."""
        n = self.start.dim
        out: dict[str, Any] = {"ok": self.ok, "reason": self.reason, "t0": self.t0,
                               "link_s": self.link_s, "bloat": self.bloat,
                               "retries": self.retries, "seconds": self.seconds,
                               "checker_rounds": self.checker_rounds,
                               "start": _zjson(self.start)}
        if self.gamma is not None:
            out.update(gamma=self.gamma.tolist(), slope=np.asarray(self.slope).tolist(),
                       intercept=np.asarray(self.intercept).tolist(), sampled_U=self.sampled_u,
                       proven_U=self.proven_u)
        if self.reach is not None and len(self.reach.interval_boxes):
            out.update(step_s=self.reach.step_s, interval_boxes=self.boxes(n).tolist())
        if self.final is not None:
            out["final"] = _zjson(self.final)
        return out


def _zjson(z: Zonotope) -> dict:
    """A zonotope as JSON (floats round-trip exactly through Python's json)."""
    return {"center": z.center.tolist(), "generators": z.generators.tolist()}


def zonotope_of(d: dict) -> Zonotope:
    """The inverse of ``_zjson``."""
    return Zonotope(np.array(d["center"], dtype=float),
                    np.array(d["generators"], dtype=float).reshape(len(d["center"]), -1))


def sample_zonotope(z: Zonotope, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n + 1, d) points of z: its center, random vertices (half) and random interior points."""
    g = z.generators
    half = n // 2
    beta = np.concatenate([np.sign(rng.uniform(-1, 1, (half, g.shape[1]))),
                           rng.uniform(-1, 1, (n - half, g.shape[1]))])
    return np.concatenate([z.center[None], z.center + beta @ g.T])


def split_zonotope(z: Zonotope, state: int | None = None) -> tuple[Zonotope, Zonotope]:
    """Two zonotopes whose union contains z: one generator g cut in half, the one that spans
    ``state`` the most (None: the longest).

    {c + β g + ...: β ∈ [-1, 1]} = (c - g/2 + β' g/2) ∪ (c + g/2 + β' g/2), β' ∈ [-1, 1]; g/2 is
    exact in binary and the rounding of c ± g/2 is covered by a box generator of 2 ulp."""
    g = z.generators
    j = int(np.argmax(np.linalg.norm(g, axis=0) if state is None else np.abs(g[state])))
    half = 0.5 * g[:, j]
    rest = np.delete(g, j, axis=1)
    parts = []
    for sign in (-1.0, 1.0):
        c = z.center + sign * half
        err = np.nextafter(4 * _U * (np.abs(z.center) + np.abs(half)), np.inf) + 1e-300
        parts.append(Zonotope(c, np.concatenate([half[:, None], rest, np.diag(err)], axis=1)))
    return parts[0], parts[1]


def _model(system: ClosedLoopSystem, slope, intercept, u) -> LinearControllerModel:
    """The engine model of a fit (the plant's disturbance channels after the outputs)."""
    a = np.asarray(slope, dtype=float)
    dist = tuple(system.contract.disturbance_bounds)
    if a.ndim == 1:
        return LinearControllerModel(slope=a, intercept=float(np.asarray(intercept).reshape(-1)[0]),
                                     residual_bounds=tuple(u[0])).with_channels(dist)
    return LinearControllerModel(slope=a, intercept=np.asarray(intercept, dtype=float),
                                 residual_bounds=tuple(tuple(p) for p in u)).with_channels(dist)


def _fit(system: ClosedLoopSystem, evaluate: Callable, region: np.ndarray, options: LinkOptions,
         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, list]:
    """Least-squares fit over ``region``: slope (m, n), intercept (m,), sampled U (m pairs)."""
    fit = linearize_batch(system.contract, evaluate, region[None], options.n_regression,
                          options.residual_scale, [rng])[0][0]
    a = np.atleast_2d(np.asarray(fit.slope, dtype=float))
    b = np.asarray(fit.intercept, dtype=float).reshape(-1)
    u = [list(fit.residual_bounds)] if a.shape[0] == 1 and np.ndim(fit.residual_bounds[0]) == 0 \
        else [list(p) for p in fit.residual_bounds]
    w = options.min_u_halfwidth          # a wider candidate only: the proof decides what holds
    u = [[min(lo, 0.5 * (lo + hi) - w), max(hi, 0.5 * (lo + hi) + w)] for lo, hi in u]
    return a, b, u


def _inside(boxes: np.ndarray, region: np.ndarray) -> bool:
    """Every box (K, n, 2) inside the region (n, 2) (closed)."""
    return bool(np.all(boxes[:, :, 0] >= region[:, 0]) and np.all(boxes[:, :, 1] <= region[:, 1]))


def _slope_arg(a: np.ndarray):
    """The model layout of one output (a vector) or m (a matrix)."""
    return a[0] if a.shape[0] == 1 else a


def continuous_link(system: ClosedLoopSystem, network: Any, controller: Callable,
                    evaluate: Callable, start: Zonotope, t0: float, link_s: float,
                    options: LinkOptions, reach_options: ReachOptions,
                    verify_options: Any, rng: np.random.Generator) -> LinkResult:
    """One continuous-time link from ``start`` over ``link_s`` (module docstring, steps 1-4)."""
    c0 = time.monotonic()
    n = system.n_states
    pts = sample_zonotope(start, options.n_sims, rng)
    dist = _disturbance_samples(system, len(pts), rng)
    h = link_s / max(1, math.ceil(link_s / options.sim_step_s - 1e-9))
    sims = simulate_loop(system.plant, controller, pts, link_s, h, None, dist).reshape(-1, n)
    bloat = options.bloat
    out = LinkResult(False, "", start, t0, link_s, sim_states=sims)
    for attempt in range(options.bloat_retries + 1):
        gamma = gamma_box(start.box(), sims, bloat)
        a, b, u = _fit(system, evaluate, gamma, options, rng)
        out.gamma, out.slope, out.intercept, out.sampled_u = gamma, a, b, u
        out.bloat, out.retries = bloat, attempt
        res = reach_step(system.plant, _model(system, _slope_arg(a), b, u), None, link_s,
                         reach_options, region=gamma, init_set=start)
        out.reach = res
        if res.status is ReachStatus.LEFT_REGION:
            bloat *= options.bloat_growth
            continue
        if not res.ok:
            out.reason = f"reach failed at t = {t0:g} s: {res.message}"
            break
        proof = prove_region_u(system, network, gamma, _slope_arg(a), b if len(b) > 1 else b[0],
                               u if len(u) > 1 else u[0],
                               verify_options, _PROOF)
        out.checker_rounds = proof.rounds
        if proof.proven is None:
            out.reason = f"t = {t0:g} s: {proof.reason}"
            break
        out.proven_u = [list(p) for p in proof.proven]
        if out.proven_u != u:          # U grew: the step again with the proven U
            res = reach_step(system.plant, _model(system, _slope_arg(a), b, out.proven_u), None,
                             link_s, reach_options, region=gamma, init_set=start)
            out.reach = res
            if res.status is ReachStatus.LEFT_REGION:
                bloat *= options.bloat_growth
                out.proven_u = None
                continue
            if not res.ok:
                out.reason = f"reach with the proven U failed at t = {t0:g} s: {res.message}"
                break
        boxes = res.interval_boxes[:, :n]
        if not (_inside(boxes, gamma) and _inside(res.final_box[None], gamma)):
            out.reason = f"t = {t0:g} s: a set is outside γ"     # the engine's own check missed
            break
        out.ok, out.final = True, res.final_set
        break
    else:
        out.reason = (f"t = {t0:g} s: the sets leave γ after {options.bloat_retries} "
                      f"growths of the bloat (last {bloat / options.bloat_growth:.3g})")
    out.seconds = time.monotonic() - c0
    return out


def _disturbance_samples(system: ClosedLoopSystem, n: int, rng: np.random.Generator
                         ) -> np.ndarray | None:
    """A constant disturbance per simulation, uniform in its bounds (None: the plant has none)."""
    d = system.contract.disturbance_bounds
    if not d:
        return None
    lo, hi = np.array(d, dtype=float).T
    return lo + rng.random((n, len(d))) * (hi - lo)


def held_plant(system: ClosedLoopSystem) -> ExpressionPlant:
    """The plant with the held network outputs as states: z = (x, φ), ẋ = f(x, φ), φ̇ = 0.

    Its control channels are the plant's disturbances (time-varying in the engine), or one
    channel the field ignores when it has none (the engine takes at least one)."""
    plant = system.plant
    if not isinstance(plant, ExpressionPlant):
        raise ValueError(f"{system.name}: a held chain needs an ExpressionPlant")
    n, m = system.n_states, system.contract.n_outputs
    n_dist = len(system.contract.disturbance_bounds)
    rhs = plant.rhs

    def held_rhs(z, w):
        return list(rhs(list(z[:n]), list(z[n:n + m]) + list(w[:n_dist]))) + [0.0] * m

    return ExpressionPlant(n_states=n + m, n_controls=max(1, n_dist), rhs=held_rhs)


def _held_engine_model(system: ClosedLoopSystem) -> LinearControllerModel:
    """The augmented plant's channels: the disturbances (a = 0, b = 0, U their bounds)."""
    n = system.n_states + system.contract.n_outputs
    d = system.contract.disturbance_bounds or ((0.0, 0.0),)
    if len(d) == 1:
        return LinearControllerModel(slope=np.zeros(n), intercept=0.0,
                                     residual_bounds=tuple(d[0]))
    return LinearControllerModel(slope=np.zeros((len(d), n)), intercept=np.zeros(len(d)),
                                 residual_bounds=tuple(tuple(p) for p in d))


def held_start(start: Zonotope, a: np.ndarray, b: np.ndarray, u: list) -> Zonotope:
    """Z = {(x, a·x + b + v): x ∈ start, v ∈ U}, with the float rounding of the map covered."""
    c, g = start.center, start.generators
    lo, hi = np.array(u, dtype=float).T
    mid = 0.5 * (lo + hi)
    rad = np.nextafter(np.maximum(np.nextafter(hi - mid, np.inf), np.nextafter(mid - lo, np.inf)),
                       np.inf)
    ac = a @ c
    phi_c = ac + b + mid
    # |fl(a c + b + mid) - (a c + b + mid)| and |fl(a G) - a G|: Higham's bound for the products,
    # two more additions of at most |a||c| + |b| + |mid| each (2 ulp each, doubled)
    err = rounding_box_of_map(a, c, g) + 8 * _U * (np.abs(a) @ np.abs(c) + np.abs(b)
                                                  + np.abs(mid) + np.abs(phi_c))
    err = np.nextafter(err, np.inf) + 1e-300
    n, m = c.shape[0], a.shape[0]
    top = np.concatenate([g, np.zeros((n, 2 * m))], axis=1)
    bot = np.concatenate([a @ g, np.diag(rad), np.diag(err)], axis=1)
    return Zonotope(np.concatenate([c, phi_c]), np.concatenate([top, bot]))


def project(z: Zonotope, n: int) -> Zonotope:
    """The first n coordinates of z (exact), without the generators that vanish there."""
    g = z.generators[:n]
    keep = np.any(g != 0.0, axis=0)
    return Zonotope(z.center[:n].copy(), g[:, keep] if keep.any() else np.zeros((n, 1)))


def held_link(system: ClosedLoopSystem, network: Any, evaluate: Callable, aug_plant, start: Zonotope,
              t0: float, period_s: float, options: LinkOptions, reach_options: ReachOptions,
              verify_options: Any, rng: np.random.Generator) -> LinkResult:
    """One control period with the output held (module docstring, "held")."""
    c0 = time.monotonic()
    n = system.n_states
    region = start.box()
    out = LinkResult(False, "", start, t0, period_s)
    a, b, u = _fit(system, evaluate, region, options, rng)
    out.gamma, out.slope, out.intercept, out.sampled_u = region, a, b, u
    proof = prove_region_u(system, network, region, _slope_arg(a), b if len(b) > 1 else b[0],
                           u if len(u) > 1 else u[0], verify_options, _PROOF)
    out.checker_rounds = proof.rounds
    if proof.proven is None:
        out.reason = f"t = {t0:g} s: {proof.reason}"
        out.seconds = time.monotonic() - c0
        return out
    out.proven_u = [list(p) for p in proof.proven]
    z0 = held_start(start, a, b, out.proven_u)
    opts = reach_options if reach_options.step_s <= period_s else \
        ReachOptions(**{**vars(reach_options), "step_s": period_s})
    res = reach_step(aug_plant, _held_engine_model(system), None, period_s, opts,
                     init_set=z0)
    out.reach = res
    if not res.ok:
        out.reason = f"reach failed at t = {t0:g} s: {res.message}"
    else:
        out.ok, out.final = True, project(res.final_set, n)
    out.seconds = time.monotonic() - c0
    return out
