"""The verifier's driver: falsify, then bound and branch, MILP on the hard leaves.

``verify(network, spec, options)`` decides a :class:`checker.spec.Spec` (a union of queries,
each an input box and a disjunction of linear violation polytopes over (X, Y)):

1. falsify every query (sampling, corners, PGD; :mod:`checker.falsify`), and report VIOLATED
   only for a point that onnxruntime on the original file confirms (:mod:`checker.confirm`);
2. branch and bound: over input boxes with CROWN / alpha-CROWN bounds (:mod:`checker.bab`) on
   networks with few inputs, over ReLU splits with beta-CROWN bounds (:mod:`checker.relu_split`)
   on ReLU networks with more than ``relu_split_inputs`` inputs (``bab_mode``);
3. boxes still undecided after ``milp_depth`` splits go to a HiGHS MILP with big-M constants from
   the CROWN bounds of the leaf (:mod:`checker.milp`), the complete fallback.

Soundness margin for an ``unsat`` answer: bounds are float64 on the exact
float64 values of the float32 weights; onnxruntime evaluates in float32. A disjunct is refuted on
a box only if a row's lower bound exceeds ``float_safety`` x the derived bound on the float32
rounding of that row over the box (:func:`checker.float_margin.float32_error`:
gamma_{n+1} (|W||h|+|b|) per layer, propagated through an interval enclosure of the rest of the
network's Jacobian;
on the TaxiNet networks ~2e-3 deg against ~7e-6 deg measured). The float64 rounding of the bound
computation itself is ~1e-13 there, five orders below that margin. The MILP's dual bound must
clear the same margin plus its own tolerance (:mod:`checker.milp`).

A disjunct without rows (a property with no output constraint, or one whose case only bounds
the inputs) is an empty conjunction: it holds at every point of the box, so every input of the
box is a counterexample. Such a query is answered from the box's midpoint and corners, confirmed
by onnxruntime like any other; if none of them survives the rounding to the file's precision
(a box containing no float32 input) the answer is UNKNOWN, never HOLDS.

Time: the whole call honours ``options.timeout_s`` (TIMEOUT otherwise); ``stats`` records the
boxes bounded, the leaf MILPs and the time per phase.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from checker.bab import branch_and_bound
from checker.relu_split import relu_branch_and_bound
from checker.confirm import confirm
from checker.errors import InputError
from checker.falsify import falsify, margins
from checker.io.onnx_graph import Network
from checker.options import VerifyOptions
from checker.spec import Spec, Verdict

__all__ = ["VerifyResult", "verify"]


@dataclass
class VerifyResult:
    """Verdict, the confirmed counterexample (x, y) for VIOLATED, seconds and statistics."""

    verdict: Verdict
    counterexample: tuple[np.ndarray, np.ndarray] | None
    seconds: float
    stats: dict = field(default_factory=dict)


def _check(network: Network, spec: Spec) -> None:
    """Sizes and boxes must make sense; InputError otherwise."""
    if spec.n_x != network.n_inputs or spec.n_y != network.n_outputs:
        raise InputError(f"the property has {spec.n_x} inputs and {spec.n_y} outputs, the network "
                         f"{network.n_inputs} and {network.n_outputs}", file=network.path or None,
                         fix="use the VNN-LIB file written for this network")
    for qi, q in enumerate(spec.queries):
        box = np.asarray(q.input_box, dtype=np.float64)
        if box.shape != (spec.n_x, 2) or not np.all(np.isfinite(box)):
            raise InputError(f"query {qi}: input box must be finite with shape ({spec.n_x}, 2)",
                             fix="bound every input X_i from both sides")
        if np.any(box[:, 0] > box[:, 1]):
            i = int(np.argmax(box[:, 0] > box[:, 1]))
            raise InputError(f"query {qi}: empty input box (X_{i} in [{box[i, 0]}, {box[i, 1]}])",
                             fix="the lower bound of each input must not exceed its upper bound")


def verify(network: Network, spec: Spec, options: VerifyOptions | None = None) -> VerifyResult:
    """Decide spec on network: VIOLATED (confirmed by onnxruntime), HOLDS, TIMEOUT or UNKNOWN."""
    options = options or VerifyOptions()
    t0 = time.monotonic()
    deadline = t0 + options.timeout_s
    _check(network, spec)
    if options.device != "cpu":
        # 'cpu' is numpy float64 (faster than torch on the CPU here: ~200k-MAC networks, and
        # `import torch` alone costs ~1.75 s per process); 'cuda' computes the same CROWN bounds
        # in torch (checker.torch_bounds; chain networks), the rest of the engine is unchanged.
        from checker.torch_bounds import check_device
        check_device(network, options.device)
    rng = np.random.default_rng(options.seed)
    stats: dict = {"queries": len(spec.queries), "boxes": 0, "leaf_calls": 0, "max_depth": 0}

    def done(verdict: Verdict, cex=None) -> VerifyResult:
        stats["seconds_total"] = time.monotonic() - t0
        return VerifyResult(verdict, cex, time.monotonic() - t0, stats)

    trivial = [q for q in spec.queries if any(len(d.b) == 0 for d in q.disjuncts)]
    for q in trivial:
        cex = confirm(network, q, _box_points(q.input_box))
        if cex is not None:
            stats["found_by"] = "no output constraint"
            return done(Verdict.VIOLATED, cex)
    for q in spec.queries:
        if any(q is t for t in trivial):
            continue
        cands = falsify(network, q, rng, options.falsify_samples, options.pgd_steps,
                        options.pgd_restarts, deadline=deadline)
        m = margins(network, q, cands)
        if np.any(m <= 0.0):
            cex = confirm(network, q, cands[m <= 0.0])
            if cex is not None:
                stats["found_by"] = "falsifier"
                return done(Verdict.VIOLATED, cex)
        if time.monotonic() > deadline:
            return done(Verdict.TIMEOUT)
    stats["seconds_falsify"] = time.monotonic() - t0

    leaf = _leaf_solver(network, options, deadline)
    undecided = bool(trivial)    # a whole box violates, but no float input of the file lies in it
    for q in spec.queries:
        if any(q is t for t in trivial):
            continue
        relu_mode = _relu_mode(network, options)
        search = relu_branch_and_bound if relu_mode else branch_and_bound
        out = search(network, q, options, deadline, leaf=leaf(q),
                     hook=_attack_hook(network, q, options, rng, deadline, stats, relu_mode))
        stats["bab_mode"] = "relu" if search is relu_branch_and_bound else "input"
        for k in ("boxes", "leaf_calls", "volume_closed"):
            stats[k] = stats.get(k, 0) + out.stats.get(k, 0)
        stats["max_depth"] = max(stats["max_depth"], out.stats.get("max_depth", 0))
        if out.status == "violated":
            stats.setdefault("found_by", "branch_and_bound")
            return done(Verdict.VIOLATED, out.counterexample)
        if out.status == "timeout":
            return done(Verdict.TIMEOUT)
        undecided |= out.status == "undecided"
    return done(Verdict.UNKNOWN if undecided else Verdict.HOLDS)


def _relu_mode(network: Network, options: VerifyOptions) -> bool:
    """Split ReLUs (not inputs)? Input splitting needs ~2^n boxes before a box is small in
    every one of n inputs, so beyond a few inputs ReLU splits are the method; they need a ReLU
    network (no Sigmoid / Tanh) and run on the CPU engine."""
    if options.bab_mode == "input" or network.has_smooth() or options.device != "cpu":
        if options.bab_mode == "relu" and network.has_smooth():
            raise InputError("bab_mode 'relu' needs a ReLU network (this one has Sigmoid/Tanh)",
                             file=network.path or None, fix="use bab_mode 'input' or 'auto'")
        return False
    return options.bab_mode == "relu" or network.n_inputs > options.relu_split_inputs


def _attack_hook(network: Network, query, options: VerifyOptions, rng: np.random.Generator,
                 deadline: float, stats: dict, relu_mode: bool):
    """A branch-and-bound hook that runs cell-projected PGD rounds (:mod:`checker.attack`).

    The search calls it once per step with the number of boxes (subdomains) it has bounded;
    round r + 1 starts once that work reaches (r + 1) x ``attack_every`` boxes (a ReLU-split
    subdomain counts 1 + ``beta_steps``: each alpha/beta step is a bound pass), ``attack_rounds``
    rounds at most. Quick proofs (most of this project's queries, a few hundred boxes) pay
    nothing; a long one at most 8 rounds. The schedule reads no clock, so every run of a query
    does the same steps in the same order and gives the same verdict, on a loaded machine as on
    an idle one (a CPU-time schedule handed out fewer rounds where BLAS threads spun: ACAS Xu
    1_5 property 2 was sat in 34 s in one run and timed out in the next). Every candidate is
    confirmed by onnxruntime.
    """
    if options.attack_every == 0 or options.attack_rounds == 0:
        return None
    from checker.attack import cell_attack
    per_box = 1 + options.beta_steps if relu_mode else 1
    state = {"round": 0}

    def hook(boxes: int):
        r = state["round"]
        if r >= options.attack_rounds or boxes * per_box < (r + 1) * options.attack_every:
            return None
        t = time.process_time()
        # a whole round (its annealed steps end in the fine search; its size is bounded by
        # checker.attack.round_points)
        cands = cell_attack(network, query, rng, r, options.attack_points,
                            options.attack_steps, deadline)
        state["round"] = r + 1
        stats["attack_rounds"] = r + 1
        stats.setdefault("attack_at_boxes", []).append(int(boxes))
        m = margins(network, query, cands)
        cex = confirm(network, query, cands[m <= 0.0]) if np.any(m <= 0.0) else None
        stats["seconds_attack"] = stats.get("seconds_attack", 0.0) + time.process_time() - t
        if cex is not None:
            stats["found_by"] = "cell attack"
        return cex
    return hook


def _box_points(box: np.ndarray) -> np.ndarray:
    """Midpoint, low and high corner of a box: candidates where any point will do."""
    box = np.asarray(box, dtype=np.float64)
    return np.stack([0.5 * (box[:, 0] + box[:, 1]), box[:, 0], box[:, 1]])


def _leaf_solver(network: Network, options: VerifyOptions, deadline: float):
    """Per query: the MILP leaf solver closure used by branch and bound."""
    from checker.milp import solve_leaf

    def for_query(q):
        def leaf(lo, hi, pending, known=None, isolate=True):
            limit = min(options.milp_time_limit_s, max(deadline - time.monotonic(), 0.0))
            if limit <= 0.0:
                return "unknown", None
            return solve_leaf(network, q, lo, hi, pending, options, limit, known, isolate)
        return leaf
    return for_query
