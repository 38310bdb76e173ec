"""Verified U of one cell: check the stored model on γ × latents, re-bloat, redo the reach step.

Paper step "∞ with verified U": the ∞ Hz pipeline fits φ ≈ a·s + b + u with a *sampled*
residual bound U over γ; nothing makes that U sound (most sampled U are broken). Per cell:

1. builds the conformance query of the stored model over γ × the full latent box, in network
   units (``checker.conformance.ConformanceQuery``) and calls ``checker.conformance.rebloat``:
   after each onnxruntime-confirmed counterexample the violated side of U grows, until both
   sides HOLD (U is then *verified*) or a side is TIMEOUT/UNKNOWN; then U is widened
   (``undecided_widen``) and verified again, at most ``undecided_retries`` times (a wider U
   leaves the proof more margin); still undecided: nothing is claimed;
2. if U had to grow, redoes the sound reach step (``reach_step``) from the cell box with the
   verified U and region = γ: still inside γ -> new successors and leaves-grid flag; leaving γ
   -> the model is not known to hold along the whole step: ``verified_unresolved`` (unsafe).
   (No γ enlargement / refit here: such a cell simply counts as unsafe, which is sound.)

Why the verified U is sound for the true model a·s + b (not only for the float query):
the query is asked for the *shrunk* bounds [U_lo + pad, U_hi − pad] and the U returned is the
proven one widened by ``pad`` again. ``pad`` (> 2·(δ + rounding)) covers
  * the slope: w = fl(a·scale) differs from a·scale by ≤ ½ ulp per entry, so
    |a·s − w·x| ≤ δ = Σ ulp(w_k)·max|x_k| over the box (x = s/scale in exact arithmetic);
  * the box: the state rows of γ/scale are moved one ulp outward, covering the division;
  * the checker forming the constants fl(U + b) (½ ulp of |U| + |b| each).
The checker's own float32-vs-float64 margins are inside its HOLDS. When the first round already
holds, the verified U equals the sampled U exactly (the proven shrunk query implies it) and the
stored reach result stands unchanged.

Cells already unsafe in the sampled graph (``unresolved`` or ``leaves_grid``) are by default not
checked (``VerifyPassOptions.skip_unsafe``): they are unsafe in the verified graph whatever U is.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from checker.conformance import ConformanceQuery, RebloatResult, rebloat
from checker.io.onnx_graph import Network
from checker.options import VerifyOptions
from reach.base.verdicts import ReachStatus, VerifiedStatus
from reach.engine.reach_step.reachability import ReachOptions, reach_step
from reach.engine.reach_step.successors import successor_cells
from reach.base.cells import cell_name, cell_number
from checker.errors import InputError
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.linear_controller import LinearControllerModel

__all__ = ["VerifyPassOptions", "VerifiedCell", "RegionU", "cell_query", "prove_region_u",
           "verify_cell", "query_pad"]


@dataclass(frozen=True)
class VerifyPassOptions:
    """How U is re-bloated and which cells are checked (the paper's x1.1 growth)."""

    growth: float = field(default=1.1, metadata={"help": "factor on U's half-width after a "
                                                         "counterexample (paper: 1.1)"})
    pad: float = field(default=1e-3, metadata={"help": "extra margin beyond a counterexample's "
                                                       "residual [deg]"})
    max_rounds: int = field(default=20, metadata={"help": "verify/re-bloat rounds per cell"})
    skip_unsafe: bool = field(default=True, metadata={"help": "do not check cells already unsafe "
                                                              "in the sampled graph"})
    undecided_retries: int = field(default=2, metadata={
        "help": "after a TIMEOUT/UNKNOWN, widen U and verify again this many times"})
    undecided_widen: float = field(default=1.2, metadata={
        "help": "factor on U's half-width before such a retry (more margin: easier proof)"})

    def __post_init__(self) -> None:
        if not isinstance(self.growth, (int, float)) or not 1.0 <= self.growth <= 10.0:
            raise InputError(f"growth must be in [1, 10], got {self.growth!r}", where="--growth",
                             fix="e.g. --growth 1.1")
        if not isinstance(self.pad, (int, float)) or not 0.0 <= self.pad <= 10.0:
            raise InputError(f"pad must be in [0, 10], got {self.pad!r}", where="--pad",
                             fix="e.g. --pad 0.001")
        if not isinstance(self.undecided_retries, int) or not 0 <= self.undecided_retries <= 20:
            raise InputError(f"undecided_retries must be an integer in [0, 20], got "
                             f"{self.undecided_retries!r}", where="--undecided-retries",
                             fix="e.g. 2")
        if not isinstance(self.undecided_widen, (int, float)) or \
                not 1.0 <= self.undecided_widen <= 10.0:
            raise InputError(f"undecided_widen must be in [1, 10], got {self.undecided_widen!r}",
                             where="--undecided-widen", fix="e.g. 1.2")
        if not isinstance(self.max_rounds, int) or not 1 <= self.max_rounds <= 1000:
            raise InputError(f"max_rounds must be an integer in [1, 1000], got "
                             f"{self.max_rounds!r}", where="--max-rounds", fix="e.g. 20")

    def to_dict(self) -> dict:
        """Plain dict (for the options hash)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class VerifiedCell:
    """What the verified pass found for one cell; ``fields()`` is what the store gets."""

    k: int
    status: VerifiedStatus
    verified_U: list[float] | None
    successors: list[int]
    leaves_grid: bool
    rounds: int
    grew: bool
    seconds: float
    history: list[dict] = field(default_factory=list)
    reach: Any = field(default=None, repr=False)     # the new ReachResult (in memory only)
    cpu_seconds: float = 0.0                          # process CPU time of this cell
    gamma: list | None = None                         # the region U was proven on, if not γ
    reason: str | None = None        # why it ends so (bounded_u.CellReason), where recorded
    proof: str | None = None         # what proves U (bounded_u.ProofKind), where recorded
    model: dict | None = None        # {"slope", "intercept"} of U when refit, else the stored
    time_boxes: dict | None = None   # the new step's sets (systems with a time property)

    def fields(self, digest: str) -> dict:
        """The cell-model fields this pass adds (``RunStore.update_cell``).

        The optional fields are always written (None when this pass has none): the store merges
        fields into the model, and a region, reason or refitted model left over from another
        pass would otherwise be read as if it belonged to this pass's U."""
        return {"verified_U": self.verified_U, "verified_status": self.status.value,
                "verified_successors": [cell_name(s) for s in self.successors],
                "verified_leaves_grid": bool(self.leaves_grid),
                "verified_rounds": self.rounds, "verified_grew": self.grew,
                "verified_broken": any("sat" in (h.get("lower"), h.get("upper"))
                                       for h in self.history),
                "verified_seconds": self.seconds, "verified_cpu_seconds": self.cpu_seconds,
                "verified_hash": digest,
                "verified_gamma": self.gamma, "verified_reason": self.reason,
                "verified_proof": self.proof,
                "verified_slope": None if self.model is None else self.model["slope"],
                "verified_intercept": None if self.model is None else self.model["intercept"],
                # tagged with this pass's hash as well: a reader checks the tag before taking
                # them for this pass's step
                "verified_time_boxes": None if self.time_boxes is None else
                {**self.time_boxes, "verified_hash": digest}}


def query_pad(box: np.ndarray, w: np.ndarray, intercept: float, u: tuple[float, float]) -> float:
    """Margin covering slope rounding δ and the constants' rounding (see module docstring)."""
    delta = float(np.sum(np.spacing(np.abs(w)) * np.max(np.abs(box), axis=1)))
    mag = abs(u[0]) + abs(u[1]) + abs(intercept) + 1.0
    return 2.0 * delta + 1e-12 * mag


def cell_query(system: ClosedLoopSystem, model: dict) -> tuple[ConformanceQuery, float]:
    """The stored model's query over γ × latents in network units, U shrunk by the pad; pad.

    Proving the returned query proves the stored U itself, unless U is narrower than 4 pads
    (then the query is about mid(U) ± pad and proves only mid(U) ± 2 pad, see ``verify_cell``).
    """
    return _output_query(system, np.asarray(model["gamma"], dtype=float), model["slope"],
                         float(model["intercept"]), model["U"], 0)


def _output_query(system: ClosedLoopSystem, gamma: np.ndarray, slope, intercept: float, u,
                  output: int) -> tuple[ConformanceQuery, float]:
    """:func:`cell_query` of one output row (slope (n,), intercept, U pair) over ``gamma``."""
    c = system.contract
    box = np.array(c.input_box(gamma), dtype=float)
    s = slice(c.n_latent, None)
    box[s, 0] = np.nextafter(box[s, 0], -np.inf)      # covers the ½-ulp division s/scale
    box[s, 1] = np.nextafter(box[s, 1], np.inf)
    w = np.zeros(c.n_inputs)
    w[s] = np.asarray(slope, dtype=float) * np.asarray(c.state_scale, dtype=float)
    b = float(intercept)
    lo, hi = (float(v) for v in u)
    pad = query_pad(box, w, b, (lo, hi))
    if hi - lo < 4 * pad:                              # degenerate U: verify the midpoint ± pad
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 2 * pad, mid + 2 * pad
    return ConformanceQuery(box, w, b, (lo + pad, hi - pad), output), pad


@dataclass
class RegionU:
    """The U_j proven over a region, one pair per network output (None: some U_j undecided)."""

    proven: list[tuple[float, float]] | None
    rounds: list[int]
    seconds: float
    reason: str = ""


def prove_region_u(system: ClosedLoopSystem, network: Network, gamma: np.ndarray, slope,
                   intercept, residual_bounds, verify_options: VerifyOptions,
                   options: VerifyPassOptions | None = None) -> RegionU:
    """Each output's U_j proven over ``gamma`` × latents by the checker's re-bloat.

    ``slope`` (n,) / (m, n), ``intercept`` b / (m,), ``residual_bounds`` a pair / m pairs: the
    two layouts of a stored model. Per output j the query of :func:`cell_query` (U_j shrunk by
    the pad) is re-bloated on its own (each side names output j only, so the rows are
    independent questions, :func:`checker.conformance.rebloat_outputs`); the U_j returned is
    the stored one when its shrunk query holds at once, else the proven one widened by the pad
    outward (the argument of the module docstring, row by row). Any row undecided: nothing."""
    from checker.conformance import _check_outputs_exist
    t0 = time.monotonic()
    options = options or VerifyPassOptions()
    a = np.asarray(slope, dtype=float)
    rows = [(a, float(intercept), tuple(residual_bounds))] if a.ndim == 1 else \
        [(a[j], float(np.asarray(intercept)[j]), tuple(residual_bounds[j]))
         for j in range(a.shape[0])]
    queries = [_output_query(system, np.asarray(gamma, dtype=float), w, b, u, j)
               for j, (w, b, u) in enumerate(rows)]
    _check_outputs_exist(network, tuple(q for q, _ in queries))
    proven: list[tuple[float, float]] = []
    rounds: list[int] = []
    for j, ((q, pad), (_, _, u)) in enumerate(zip(queries, rows)):
        res = _rebloat_with_retries(network, q, verify_options, options)
        rounds.append(len(res.history))
        if not res.verified:
            last = res.history[-1] if res.history else {}
            return RegionU(None, rounds, time.monotonic() - t0,
                           f"U of output {j} undecided (lower {last.get('lower')}, upper "
                           f"{last.get('upper')} after {len(res.history)} rounds)")
        lo, hi = (float(v) for v in u)
        if len(res.history) == 1 and hi - lo >= 4 * pad:
            proven.append((lo, hi))           # the shrunk query holds: U itself is proven
        else:
            plo, phi = res.residual_bounds
            proven.append((float(np.nextafter(plo - pad, -np.inf)),
                           float(np.nextafter(phi + pad, np.inf))))
    return RegionU(proven, rounds, time.monotonic() - t0)


def _rebloat_with_retries(network: Network, q: ConformanceQuery, verify_options: VerifyOptions,
                          options: VerifyPassOptions) -> RebloatResult:
    """``rebloat``; after an undecided end, widen the last U and go on (bounded retries).

    Sound: only a final HOLDS makes a U verified; widening only ever asks a weaker question.
    """
    history: list[dict] = []
    res = None
    for _ in range(options.undecided_retries + 1):
        left = options.max_rounds - len(history)
        if left < 1:
            break
        res = rebloat(network, q, verify_options, growth=options.growth, pad=options.pad,
                      max_rounds=left)
        history += res.history
        if res.verified:
            break
        lo, hi = res.residual_bounds     # widen only the sides left undecided
        last, mid, f = res.history[-1], 0.5 * (lo + hi), options.undecided_widen
        undecided = {s for s in ("lower", "upper") if last[s] in ("timeout", "unknown")}
        q = q.with_bounds(mid - f * (mid - lo) if "lower" in undecided else lo,
                          mid + f * (hi - mid) if "upper" in undecided else hi)
    assert res is not None
    return RebloatResult(res.residual_bounds, res.verified, history)


def _leaves(system: ClosedLoopSystem, boxes: np.ndarray) -> bool:
    """Whether any box (K, d, 2) reaches outside the grid."""
    g = system.grid
    boxes = np.asarray(boxes, dtype=float).reshape(-1, len(g.shape), 2)
    return bool(boxes.size and (np.any(boxes[:, :, 0] < np.array(g.low)) or
                                np.any(boxes[:, :, 1] > np.array(g.high))))


def verify_cell(system: ClosedLoopSystem, network: Network, k: int, model: dict,
                verify_options: VerifyOptions, reach_options: ReachOptions,
                options: VerifyPassOptions | None = None) -> VerifiedCell:
    """The verified-U outcome of cell k from its stored model (module docstring)."""
    c0 = time.process_time()
    out = _verify_cell(system, network, k, model, verify_options, reach_options, options)
    out.cpu_seconds = time.process_time() - c0
    return out


def _verify_cell(system: ClosedLoopSystem, network: Network, k: int, model: dict,
                 verify_options: VerifyOptions, reach_options: ReachOptions,
                 options: VerifyPassOptions | None) -> VerifiedCell:
    """verify_cell without the CPU-time bookkeeping."""
    options = options or VerifyPassOptions()
    t0 = time.monotonic()
    succ0 = [cell_number(s) for s in model["successors"]]
    if options.skip_unsafe and (model["status"] != "ok" or model["leaves_grid"]):
        return VerifiedCell(k, VerifiedStatus.NOT_CHECKED, None, [], True, 0, False, 0.0)
    q, pad = cell_query(system, model)
    res = _rebloat_with_retries(network, q, verify_options, options)
    rounds = len(res.history)
    if not res.verified:
        return VerifiedCell(k, VerifiedStatus.UNDECIDED, None, [], True, rounds, rounds > 1,
                            time.monotonic() - t0, res.history)
    degenerate = model["U"][1] - model["U"][0] < 4 * pad     # query was not U shrunk by pad
    if rounds == 1 and model["status"] == "ok" and not degenerate:
        # the shrunk sampled U holds, so the sampled U itself is verified and the stored reach
        # step (made with exactly this U, region γ) stands: its successors are sound
        u = [float(v) for v in model["U"]]
        return VerifiedCell(k, VerifiedStatus.VERIFIED, u, succ0, bool(model["leaves_grid"]),
                            1, False, time.monotonic() - t0, res.history)
    lo, hi = res.residual_bounds     # proven for the shrunk query: widen by the pad again
    u = [float(np.nextafter(lo - pad, -np.inf)), float(np.nextafter(hi + pad, np.inf))]
    lin = LinearControllerModel(slope=np.asarray(model["slope"], dtype=float),
                                intercept=float(model["intercept"]), residual_bounds=tuple(u))
    gamma = np.asarray(model["gamma"], dtype=float)
    rr = reach_step(system.plant, lin, np.asarray(model["box"], dtype=float), system.step_s,
                    reach_options, region=gamma)
    parts = [np.asarray(rr.interval_boxes, dtype=float).reshape(-1, gamma.shape[0], 2)]
    if rr.final_box is not None:
        parts.append(np.asarray(rr.final_box, dtype=float)[None])
    out = _leaves(system, np.concatenate(parts))
    if rr.status is not ReachStatus.OK:
        return VerifiedCell(k, VerifiedStatus.VERIFIED_UNRESOLVED, u, [], True, rounds,
                            rounds > 1,
                            time.monotonic() - t0, res.history, rr)
    succ, final_leaves = successor_cells(system.grid, rr.final_set, rr.final_box,
                                          reach_options.successors_from_set)
    return VerifiedCell(k, VerifiedStatus.VERIFIED, u, list(succ), out or bool(final_leaves),
                        rounds, rounds > 1, time.monotonic() - t0, res.history, rr)
