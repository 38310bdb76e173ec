"""Closed-loop simulations with the network in the loop (paper step "simulate", per cell).

For each cell: ``n_sims`` start states (the cell's 2^n corners, then uniform random points),
each integrated over ``sim_time_s`` with a fixed-step explicit Runge-Kutta method; at every
stage the network is called with *fresh* random latents, as the paper's ``sim_cell.py`` draws new
latents at each right-hand-side call. Cells of a chunk are integrated together, so one network
call covers ``n_cells × n_sims`` rows.

Why nothing here needs to be sound: the end points only *choose* γ (the region over which the
linear model is fitted). The reach engine checks that every reach set of the abstract loop stays
in γ, and a cell whose sets leave γ gets a larger γ (see ``cell_step``). A poor integrator or an
unlucky sample costs retries, never soundness. The paper integrated with scipy's adaptive RK45;
we use a fixed step (default Heun, 0.1 s) to keep the network calls batched and their number known.

A network with m outputs gives φ (N, m); a plant with disturbance channels after them
(``contract.disturbance_bounds``) gets them drawn uniformly from their bounds at every stage, as
the latents are.

Glossary: corner = vertex of the cell box; stage = one right-hand-side evaluation.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from reach.base.options import PipelineOptions, SimMethod
from checker.errors import InputError
from reach.engine.abstraction.samples import start_states
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.plant import controls_2d

__all__ = ["SimResult", "simulate"]

# Butcher tableaus (a, b) of the explicit methods; c follows from a.
_TABLEAU: dict[SimMethod, tuple[list[list[float]], list[float]]] = {
    SimMethod.EULER: ([], [1.0]),
    SimMethod.HEUN: ([[1.0]], [0.5, 0.5]),
    SimMethod.RK4: ([[0.5], [0.0, 0.5], [0.0, 0.0, 1.0]], [1 / 6, 1 / 3, 1 / 3, 1 / 6]),
}


# End states beyond this are an overflow in all but name: the region around them (widened by
# bf) and a uniform draw over it would overflow float64 next.
_STATE_LIMIT = 1e300


@dataclass(frozen=True)
class SimResult:
    """Start and end states per cell: ``start`` has shape (n_cells, n_sims, n_states), ``end``
    the same, or with ``PipelineOptions.sim_stop`` one (n_c, n_states) array per cell (its
    first n_c runs); ``network_calls``: right-hand-side calls per run."""

    start: np.ndarray
    end: np.ndarray
    network_calls: int


def _controlled_field(system: ClosedLoopSystem, network: Callable[[np.ndarray], np.ndarray],
                      rngs: list[np.random.Generator], n_per_cell: int
                      ) -> Callable[[np.ndarray], np.ndarray]:
    """x (C·N, d) -> f(x, network(z, x)) with fresh latents z per row and call (and fresh
    disturbances w after the network's outputs, if the plant has any)."""
    c = system.contract
    lo, hi = np.asarray(c.latent_low), np.asarray(c.latent_high)
    dist = np.asarray(getattr(c, "disturbance_bounds", ()), dtype=float).reshape(-1, 2)

    def rhs(x: np.ndarray) -> np.ndarray:
        z = np.concatenate([r.uniform(lo, hi, size=(n_per_cell, len(lo))) for r in rngs])
        phi = network(c.network_input(x, z))
        if len(dist):
            w = np.concatenate([r.uniform(dist[:, 0], dist[:, 1], size=(n_per_cell, len(dist)))
                                for r in rngs])
            phi = np.concatenate([controls_2d(phi, len(x)), w], axis=1)
        return system.plant.f(x, phi)

    return rhs


# Sequential simulations (``PipelineOptions.sim_stop`` > 0): runs per round, as a fraction of
# ``n_sims``, and the rounds every cell takes before its end points may stop (half of them).
SIM_ROUND_FRACTION = 4
SIM_MIN_ROUNDS = 2


def _drawn_inputs(system: ClosedLoopSystem, rngs: list[np.random.Generator], n: int,
                  n_calls: int) -> list[tuple[list[np.ndarray], list[np.ndarray]]]:
    """Per cell, the latents (and disturbances) of every right-hand-side call, (n, ·) each,
    drawn from the cell's stream in the order :func:`_controlled_field` draws them (call by
    call, latents then disturbances), so a run's inputs do not depend on how many runs of the
    cell are integrated together."""
    c = system.contract
    lo, hi = np.asarray(c.latent_low), np.asarray(c.latent_high)
    dist = np.asarray(getattr(c, "disturbance_bounds", ()), dtype=float).reshape(-1, 2)
    out = []
    for r in rngs:
        zs, ws = [], []
        for _ in range(n_calls):
            zs.append(r.uniform(lo, hi, size=(n, len(lo))))
            if len(dist):
                ws.append(r.uniform(dist[:, 0], dist[:, 1], size=(n, len(dist))))
        out.append((zs, ws))
    return out


def _integrate(system: ClosedLoopSystem, network: Callable[[np.ndarray], np.ndarray],
               x: np.ndarray, inputs: Callable[[int], tuple[np.ndarray, np.ndarray | None]],
               options: PipelineOptions) -> np.ndarray:
    """The explicit Runge-Kutta runs from the rows x (N, d); ``inputs(call)`` gives the
    latents (N, n_z) and disturbances (N, n_w) or None of right-hand-side call ``call``."""
    c = system.contract
    a, b = _TABLEAU[options.sim_method]
    n_steps = max(1, int(round(options.sim_time_s / options.sim_step_s)))
    h = options.sim_time_s / n_steps
    call = 0

    def rhs(xs: np.ndarray) -> np.ndarray:
        z, w = inputs(call)
        phi = network(c.network_input(xs, z))
        if w is not None:
            phi = np.concatenate([controls_2d(phi, len(xs)), w], axis=1)
        return system.plant.f(xs, phi)

    for _ in range(n_steps):
        ks: list[np.ndarray] = []
        for stage in range(len(b)):
            xs = x if stage == 0 else x + h * sum(w * k for w, k in zip(a[stage - 1], ks))
            ks.append(rhs(xs))
            call += 1
        x = x + h * sum(w * k for w, k in zip(b, ks))
    return x


def _hull_stable(before: np.ndarray, after: np.ndarray, tol: float) -> bool:
    """Whether the box hull (d, 2) of a cell and its end points moved by at most ``tol`` × its
    width per state between two rounds (γ is this hull widened by bf × width)."""
    width = after[:, 1] - after[:, 0]
    return bool(np.all(np.abs(after - before) <= tol * width[:, None]))


def _sequential_ends(system: ClosedLoopSystem, network: Callable[[np.ndarray], np.ndarray],
                     boxes: np.ndarray, start: np.ndarray, options: PipelineOptions,
                     rngs: list[np.random.Generator], n_calls: int,
                     tol: float) -> list[np.ndarray]:
    """The end points of a prefix of each cell's runs, in rounds of n_sims/SIM_ROUND_FRACTION
    runs (every cell of the batch integrated together): a cell stops after round r >=
    SIM_MIN_ROUNDS once the hull of its box and end points moved by at most ``tol`` × its
    width since round r - 1 (:func:`_hull_stable`), else it runs all n_sims.

    A prefix of the runs is a sample of the same distribution (start states: corners, then
    i.i.d. uniform; latents drawn per run and call as the one-batch path draws them), so the
    end points only choose γ from fewer runs; nothing here needs to be sound (module
    docstring)."""
    n = options.n_sims
    drawn = _drawn_inputs(system, rngs, n, n_calls)
    step = max(1, -(-n // SIM_ROUND_FRACTION))
    ends: list[list[np.ndarray]] = [[] for _ in rngs]
    hulls: list[np.ndarray | None] = [None] * len(rngs)
    active, at, rnd = list(range(len(rngs))), 0, 0
    while active:
        rnd += 1
        stop = min(at + step, n)
        dist = bool(drawn[0][1])

        def inputs(call: int, rows=slice(at, stop), cells=tuple(active)):
            z = np.concatenate([drawn[i][0][call][rows] for i in cells])
            w = np.concatenate([drawn[i][1][call][rows] for i in cells]) if dist else None
            return z, w
        x0 = np.concatenate([start[i, at:stop] for i in active])
        x = _integrate(system, network, x0, inputs, options)
        still = []
        for j, i in enumerate(active):
            ends[i].append(x[j * (stop - at):(j + 1) * (stop - at)])
            if stop >= n:
                continue
            pts = np.concatenate(ends[i])
            hull = np.stack([np.minimum(boxes[i][:, 0], pts.min(axis=0)),
                             np.maximum(boxes[i][:, 1], pts.max(axis=0))], axis=1)
            if not (rnd >= SIM_MIN_ROUNDS and hulls[i] is not None
                    and _hull_stable(hulls[i], hull, tol)):
                still.append(i)
            hulls[i] = hull
        active, at = still, stop
    return [np.concatenate(e) for e in ends]


@np.errstate(over="ignore", invalid="ignore")          # an overflow is refused at the end
def simulate(system: ClosedLoopSystem, network: Callable[[np.ndarray], np.ndarray],
             boxes: np.ndarray, options: PipelineOptions,
             rngs: list[np.random.Generator]) -> SimResult:
    """Simulate ``options.n_sims`` runs from each box (C, d, 2), one generator per cell.

    With ``options.sim_stop`` > 0 a cell's runs go in rounds and stop once the hull of its end
    points is stable (:func:`_sequential_ends`): ``end`` is then a list of (n_c, d) arrays,
    one per cell, n_c <= n_sims (``start`` keeps every drawn start state)."""
    boxes = np.asarray(boxes, dtype=float)
    n_cells, d = boxes.shape[0], boxes.shape[1]
    n = options.n_sims
    start = np.stack([start_states(b, n, r) for b, r in zip(boxes, rngs)])
    a, b = _TABLEAU[options.sim_method]
    n_steps = max(1, int(round(options.sim_time_s / options.sim_step_s)))
    calls = n_steps * len(b)
    stop_tol = float(getattr(options, "sim_stop", 0.0))
    if stop_tol > 0:
        ends = _sequential_ends(system, network, boxes, start, options, rngs, calls, stop_tol)
        _check_finite(np.concatenate(ends))
        return SimResult(start=start, end=ends, network_calls=calls)
    rhs = _controlled_field(system, network, rngs, n)
    h = options.sim_time_s / n_steps
    x = start.reshape(n_cells * n, d).copy()
    for _ in range(n_steps):
        ks: list[np.ndarray] = []
        for stage in range(len(b)):
            xs = x if stage == 0 else x + h * sum(w * k for w, k in zip(a[stage - 1], ks))
            ks.append(rhs(xs))
        x = x + h * sum(w * k for w, k in zip(b, ks))
    _check_finite(x)
    return SimResult(start=start, end=x.reshape(n_cells, n, d), network_calls=calls)


def _check_finite(x: np.ndarray) -> None:
    if not np.all(np.abs(x) <= _STATE_LIMIT):       # NaN and inf fail this too
        # the end points choose the cell's region: an inf one is no region (huge network
        # outputs, or a plant driven out of float64)
        raise InputError("the simulated closed loop overflows float64 (states reach inf): "
                         "the network's outputs are far too large for the plant",
                         where="simulate", fix="check the controller network's weights (give "
                         "the trained controller)")
