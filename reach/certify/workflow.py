"""`reach certify RUN`: the certified analysis, every stage chained, resumable and idempotent.

A cell is **certified** when it has a *proven* U over its region γ (φ(x) − a·s − b ∈ U for every
x in γ × latents), a sound reach step of the abstract loop with that U whose every time-interval
set stays inside γ, and sound successors. The stages, each one a resumable driver that skips what
its store already holds with the same options:

1. ``analysis``   the ∞ Hz pipeline (``reach run``): γ, the fit a·s + b, a *sampled* U, the
                  reach step and successors. γ grows with the ``escape`` rule by default.
2. ``bounds``     sound per-cell control bounds over cell × latents (``reach run --hz 1
                  --control-bounds sound``) into ``RUN/bounds-1hz``: a complete 1 Hz baseline
                  run as a by-product (its row goes into the report). Then the *loosest*
                  cells (bounds more than ``loose_margin_deg`` beyond the values seen there,
                  both sides summed; at most ``loose_max_cells``, loosest first) get bounds
                  with the refine budget into ``RUN/bounds-loose``, before any U is proven:
                  U over γ is a hull over γ's cells, so one loose cell widens the U of every
                  γ that holds it. Stages 3 and 4 use the per-cell intersection of both runs.
3. ``u-from-bounds``  each cell's U proven from those bounds (``reach verify --u-from-bounds``),
                  γ growing towards the escape when the proven U's set leaves it.
4. ``refine``     the cells whose loose bounds keep cells unresolved (what ``reach refine-list``
                  picks) get bounds with a larger budget (``RUN/bounds-refined``); the unresolved
                  cells are proven again from the per-cell intersection of both bounds runs.
5. ``checker``    the cells still unresolved or undecided go to the checker's re-bloat (every
                  counterexample confirmed by onnxruntime, U grown until both sides hold);
                  for P1 only those safe on the sampled graph (the others cannot become safe).
6. ``sharpen``    the cells that cost the certified P1 (safe in the sampled P1, unsafe in the
                  certified one, where the loss starts: :mod:`reach.graph.p1_gap`) get
                  more proofs from the same bounds (the cell's box in parts, the minimax model,
                  regions shrunk to the reach sets) and keep the successors all of them
                  share, in rounds, at most ``sharpen_max_cells`` in all (:mod:`reach.passes.sharpen`).
7. ``tighten``    the cells that still cost the certified P1 (safe in the sampled P1, unsafe in the
                  certified one, where the loss starts: :mod:`reach.graph.p1_gap`) get the
                  checker's re-bloat too, in rounds, at most ``tighten_max_cells`` in all; a
                  cell keeps both proofs and uses the intersection of their successors when
                  both are usable, else the better one (:mod:`reach.passes.tighten`).

Why the end result is sound: every stage after the first only writes a cell's ``verified_*``
fields from a proof (interval arithmetic over sound bounds, or an ``unsat`` of the checker;
stages 6 and 7 add proofs of one cell, each sound on its own, and use the intersection of their
successors, or stage 7 picks the better of two), a
cell without such fields counts as unsafe, and the certified graph (:mod:`reach.results.certified`) uses
only verified successors. Stages 3-5 each keep the cells a later stage decided (their pass hashes
are passed on as ``keep_hashes``), so a rerun redoes nothing and undoes nothing.

A system with a time-window property (``ClosedLoopSystem.time_property``) is **falsified
first**: the loop is simulated with the ONNX network in it for the continuous controller (stored
with RUN) and for the bounds run's sampled one (stored with that run, whose reach sets are then
a fixed-frequency analysis at ``ClosedLoopSystem.certify_bounds_hz``). A continuous-time
property already violated by a replayed counterexample gets no proof effort (said in the
output); the cells are certified all the same. ``cells="reachable"`` certifies only the cells the
property's graph reaches (:mod:`reach.passes.reachable`): stage 1 frontier by frontier, stages 2-5
on the cells stored, and again while the verified successors reach cells not computed yet (the
verified graph closed, up to ``max_rounds``) -- for a violated property one round only.

A system whose property is a box over a window or at an instant (the n-D ARCH-COMP systems)
is not certified on the cell graph but by a set chain from its initial box
(:mod:`reach.passes.set_chain`, continuous or held at ``hz``; :mod:`reach.certify.chain`).

A controller with m > 1 outputs runs stages 1-3 (each output's bounds and each U_j proven from
them); the stages that refine or re-bloat one output's U (loose and refined bounds, the
checker, sharpen, tighten) and the sampled-data proofs are skipped, and said so: every cell
without a stage-3 proof stays unsafe, so the certified graph is sound, only smaller.

Front-end-side module: it calls the drivers and touches the stores; the per-cell work is theirs.
"""
from __future__ import annotations

import os
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from typing import TYPE_CHECKING, Callable

from reach.base.cells import cell_number, models_by_cell
from checker.errors import InputError
from reach.certify.stage_report import StageReport

if TYPE_CHECKING:                       # `reach --help` imports this module: no numpy there
    import numpy as np

__all__ = ["CertifyRequest", "CertifyOptions", "StageReport", "certify", "run_defaults",
           "BOUNDS_DIR", "REFINED_DIR", "LOOSE_DIR", "bounds_dir_name", "CELLS_ALL",
           "CELLS_REACHABLE", "parse_periods"]

BOUNDS_DIR = "bounds-1hz"          # the stage-2 bounds run, inside RUN
REFINED_DIR = "bounds-refined"     # the stage-4 refined bounds run, inside RUN
LOOSE_DIR = "bounds-loose"         # stage 2's refined loosest cells, inside RUN
CELLS_ALL, CELLS_REACHABLE = "all", "reachable"
# stage 1's sequential simulations and regression (PipelineOptions.sim_stop and
# regression_stop): on 64 paper-grid cells 0.41x the network evaluations of the paper's 300
# runs and 10,000 rows, sampled U 0.97x as wide (median); γ only chooses where U is proven
CERTIFY_SIM_STOP = CERTIFY_REGRESSION_STOP = 0.02


def bounds_dir_name(system) -> str:
    """The stage-2 folder inside RUN: ``bounds-<F>hz`` at the system's ``certify_bounds_hz``
    (TaxiNet: ``BOUNDS_DIR``)."""
    return f"bounds-{system.certify_bounds_hz:g}hz"


def parse_periods(text: str) -> tuple[float, ...]:
    """``0.01,0.02,0.05`` -> (0.01, 0.02, 0.05): the periods of ``--max-period``, sorted."""
    try:
        return tuple(sorted({float(t) for t in text.split(",") if t.strip()}))
    except ValueError:
        raise ValueError(f"not a comma list of seconds: {text!r}") from None


# the flags whose names differ from their option's (the rest: --name-with-dashes)
@dataclass(frozen=True)
class CertifyOptions:
    """The certify chain's own knobs (each stage's method options keep their defaults)."""

    gamma_retries: int = field(default=8, metadata={
        "flag": "--gamma-retries", "help": "gamma growths towards the escape with a proven U"})
    refine_margin_deg: float = field(default=0.1, metadata={
        "flag": "--refine-margin",
        "help": "how far (in the network output's unit: TaxiNet deg, the pendulum N·m) a "
                "cell's bounds may exceed the values seen before it is refined"})
    refine_max_boxes: int = field(default=2000, metadata={
        "flag": "--refine-max-boxes",
        "help": "branch-and-bound budget per cell and side of the refined cells (stage 4)"})
    refine_max_cells: int | None = field(default=None, metadata={
        "flag": "--refine-max-cells", "type": int,
        "help": "refine at most this many cells, those whose bounds exceed the values seen "
                "the most (default: every cell that needs it)"})
    # stage 2's budget per cell and side for every cell (None: the bounds' default, 500).
    # 250: the loosest cells (loose_margin_deg) get refine_max_boxes next, so a larger first
    # budget mostly re-buys what that pass buys anyway; on the paper grid 500 would cost ~20
    # more minutes in stage 2a and still leave ~1700 loose cells (docs/benchmarks-history.md,
    # "control bounds: the budget")
    max_boxes: int | None = field(default=250, metadata={
        "flag": "--max-boxes", "type": int,
        "help": "branch-and-bound budget per cell and side of the first bounds run (the "
                "loosest cells then get --refine-max-boxes)"})
    # cells per state sharing a bounds tree, stages 2 and 4 (None: the bounds' default)
    block_side: int | None = field(default=None, metadata={
        "flag": "--block-side", "type": int,
        "help": "cells per state of the blocks that share one bounds tree, both bounds runs "
                "(default: that of `reach run --hz 1`, 2; 1 = a tree per cell, tighter on "
                "large cells such as the 32 x 32 grid's)"})
    checker_timeout_s: float = field(default=20.0, metadata={
        "flag": "--checker-timeout", "help": "checker seconds per side of U"})
    # a work budget gives the same verdicts on a loaded machine as on an idle one; with it the
    # timeout only guards against a hang
    checker_max_boxes: int | None = field(default=None, metadata={
        "flag": "--checker-max-boxes", "type": int,
        "help": "checker branch-and-bound boxes per side of U, then undecided (default: the "
                "checker's own, 2,000,000); the verdicts then do not depend on machine load"})
    checker: bool = field(default=True, metadata={              # run stage 5 at all
        "flag": "--no-checker", "switch": True,
        "help": "skip the checker stages (5, and 7 whatever --tighten-max-cells says)"})
    # stage 5 also on cells unsafe on the sampled graph (no proof makes them P1-safe)
    checker_all_cells: bool = field(default=False, metadata={
        "flag": "--checker-all-cells", "switch": True,
        "help": "stage 5: also the unresolved cells that are unsafe on the sampled graph (by "
                "default left out: no proof makes them P1-safe; systems with a time-window "
                "property always get every cell)"})
    sharpen_max_cells: int = field(default=2000, metadata={
        "flag": "--sharpen-max-cells",
        "help": "stage 6: at most this many cells that cost the certified P1 get more proofs "
                "from the bounds, in all (counting earlier calls; 0 = off)"})
    sharpen_split: int = field(default=2, metadata={
        "flag": "--sharpen-split",
        "help": "stage 6: parts per state a sharpened cell is split into, each reached on its "
                "own (1 = the whole cell)"})
    tighten_max_cells: int = field(default=40, metadata={
        "flag": "--tighten-max-cells",
        "help": "stage 7: at most this many cells that cost the certified P1 get the checker's "
                "re-bloat, in all (counting earlier calls; 0 = off)"})
    loose_margin_deg: float = field(default=0.5, metadata={
        "flag": "--loose-margin",
        "help": "stage 2: a cell whose bounds exceed the values seen there by more than this "
                "(both sides summed, the output's unit) is loose and gets the refine budget "
                "before any U is proven"})
    loose_max_cells: int = field(default=2000, metadata={
        "flag": "--loose-max-cells",
        "help": "stage 2: refine at most this many loose cells, the loosest first (0 = off)"})
    max_periods_s: tuple[float, ...] = field(default=(), metadata={
        "flag": "--max-period", "type": parse_periods,
        "help": "after the stages: certify each cell for every sampling of the controller with "
                "gaps <= H seconds (any jitter; output held), for each H of a comma list, e.g. "
                "0.01,0.02,0.05; stored beside the ∞ Hz answer, which is unchanged "
                "(docs/sampled-data.md) (default: none)"})
    delay_s: float = field(default=0.0, metadata={
        "flag": "--delay",
        "help": "with --max-period: the controller's output is applied up to this many "
                "seconds after its sample"})

    def __post_init__(self) -> None:
        checks = (("gamma_retries", isinstance(self.gamma_retries, int)
                   and 0 <= self.gamma_retries <= 50, "an integer in [0, 50]"),
                  ("refine_margin_deg", self.refine_margin_deg >= 0, ">= 0"),
                  ("refine_max_boxes", isinstance(self.refine_max_boxes, int)
                   and self.refine_max_boxes >= 1, "an integer >= 1"),
                  ("refine_max_cells", self.refine_max_cells is None or (
                      isinstance(self.refine_max_cells, int) and self.refine_max_cells >= 0),
                   "an integer >= 0"),
                  ("max_boxes", self.max_boxes is None or (isinstance(self.max_boxes, int)
                                                           and self.max_boxes >= 1),
                   "an integer >= 1"),
                  ("block_side", self.block_side is None or (isinstance(self.block_side, int)
                                                             and self.block_side >= 1),
                   "an integer >= 1"),
                  ("checker_timeout_s", self.checker_timeout_s > 0, "> 0"),
                  ("checker_max_boxes", self.checker_max_boxes is None or (
                      isinstance(self.checker_max_boxes, int) and self.checker_max_boxes >= 1),
                   "an integer >= 1"),
                  ("sharpen_max_cells", isinstance(self.sharpen_max_cells, int)
                   and self.sharpen_max_cells >= 0, "an integer >= 0"),
                  ("sharpen_split", isinstance(self.sharpen_split, int)
                   and 1 <= self.sharpen_split <= 8, "an integer in [1, 8]"),
                  ("tighten_max_cells", isinstance(self.tighten_max_cells, int)
                   and self.tighten_max_cells >= 0, "an integer >= 0"),
                  ("loose_margin_deg", self.loose_margin_deg >= 0, ">= 0"),
                  ("loose_max_cells", isinstance(self.loose_max_cells, int)
                   and self.loose_max_cells >= 0, "an integer >= 0"),
                  ("checker_all_cells", isinstance(self.checker_all_cells, bool),
                   "True or False"),
                  ("max_periods_s", isinstance(self.max_periods_s, tuple) and all(
                      isinstance(h, (int, float)) and 0 <= h < float("inf")
                      for h in self.max_periods_s), "a comma list of periods >= 0 [s]"),
                  ("delay_s", isinstance(self.delay_s, (int, float))
                   and 0 <= self.delay_s < float("inf"), "a number >= 0 [s]"))
        for name, ok, rule in checks:
            if not ok:
                raise InputError(f"{name} must be {rule}, got {getattr(self, name)!r}",
                                 where=next(f.metadata["flag"] for f in fields(self)
                                            if f.name == name),
                                 fix=f"give {rule}")


@dataclass(frozen=True)
class CertifyRequest:
    """Which network, system, grid and folder; where the cells run (``reach.runner``)."""

    run_dir: str
    network_path: str
    system: str = "taxinet"
    grid_shape: tuple[int, ...] = (128, 128)
    workers: int | None = 1                 # local processes (None = all cores)
    scheduler: str | None = None            # or a Dask scheduler address / local:N
    progress: bool = True
    recompute: bool = False                 # the folders may hold cells of other options:
                                            # recompute them with certify's (the rest go stale)
    cells: str = CELLS_ALL                  # or CELLS_REACHABLE (a system with a time property)
    max_rounds: int = 10                    # CELLS_REACHABLE: rounds closing the verified graph
    hz: float | None = None                 # a box-property system: the controller held at
                                            # 1/hz s (None: continuous; reach.passes.set_chain)
    chain_options: object = None            # its ChainOptions (None: the defaults)


Echo = Callable[[str], None]


def certify(req: CertifyRequest, pipeline_options=None, reach_options=None,
            options: CertifyOptions | None = None,
            echo: Echo = lambda s: None) -> list[StageReport]:
    """Run (or resume) every stage of the certified analysis into ``req.run_dir``."""
    from reach.engine.reach_step.reachability import ReachOptions
    from reach.base.options import GammaGrowth, PipelineOptions
    from reach.systems.registry import build_system
    from reach.systems.inputs import load_controller

    options = options or CertifyOptions()
    system = build_system(req.system, tuple(req.grid_shape))
    load_controller(req.network_path, system)          # a network outside the contract: now
    from reach.passes.set_chain import chain_applies
    if chain_applies(system):           # a box property: a set chain from the initial box
        from reach.certify.chain import certify_chain
        return certify_chain(req, system, req.chain_options, echo)
    if req.hz is not None and req.hz != float("inf"):
        raise InputError(f"--hz is for the systems with a box property; {system.name} is "
                         f"certified continuously (its sampled-data proofs: --max-period)",
                         where="--hz", fix="leave --hz out, or give --max-period H")
    _check_cells_mode(req, system)
    _check_periods(options, system)
    # the simulations last one graph step of the system (TaxiNet: the defaults); runs and
    # fit samples stop once γ and the fit are stable (U's proof comes from the bounds)
    pipeline_options = pipeline_options or PipelineOptions(
        gamma_growth=GammaGrowth.ESCAPE, regression_stop=CERTIFY_REGRESSION_STOP,
        sim_stop=CERTIFY_SIM_STOP, **system.pipeline_defaults())
    reach_options = reach_options or ReachOptions()
    _check_existing_run(req)
    bounds = os.path.join(req.run_dir, bounds_dir_name(system))
    falsified = _falsify_first(req, system, bounds, echo)
    violated = bool(falsified[0] and falsified[0].get("counterexample"))
    if violated:
        echo("the property is violated by a simulated counterexample: no proof is spent on "
             "it; the cells are certified all the same"
             + (" (one round of its reachable cells)" if req.cells == CELLS_REACHABLE else ""))
    rounds = req.max_rounds if req.cells == CELLS_REACHABLE and not violated else 1
    reports: list[StageReport] = []
    for r in range(rounds):
        tag = f"round {r + 1}: " if req.cells == CELLS_REACHABLE else ""
        echo(f"{tag}1/7 the ∞ Hz analysis (sampled U)")
        first = _analysis_stage(req, system, pipeline_options, reach_options,
                                follow_verified=rounds > 1)
        _record_falsification(req.run_dir, bounds, falsified)
        if r and first.computed == 0:
            break                       # the verified successors reach no new cell: closed
        reports.append(first)
        _later_stages(req, system, bounds, reach_options, options, echo, tag, reports)
    _record_falsification(req.run_dir, bounds, falsified)
    _record_proofs(req, options, bounds, os.path.join(req.run_dir, LOOSE_DIR),
                   os.path.join(req.run_dir, REFINED_DIR))
    if _n_outputs(system) == 1:
        reports.extend(_sampled_data_stages(req, options, echo))
    elif options.max_periods_s:
        echo("sampled data: skipped (the proofs for sampling gaps take one network output)")
    return reports


def _n_outputs(system) -> int:
    """The number of network outputs of the system's contract (1 for a scalar controller)."""
    return int(getattr(system.contract, "n_outputs", 1))


def _sampled_data_stages(req: CertifyRequest, options: CertifyOptions,
                         echo: Echo) -> list[StageReport]:
    """Each certified cell's proof at every ``--max-period`` H (and ``--delay`` D), stored
    beside the ∞ Hz answer (:mod:`reach.passes.sampled_data`); H = D = 0 is that answer."""
    from reach.engine.proofs.sampled_data import SampledDataOptions
    from reach.passes.sampled_data import sampled_data_run

    out = []
    for h in options.max_periods_s:
        q = SampledDataOptions(max_period_s=h, delay_s=options.delay_s)
        if q.lag_s == 0.0:
            continue                    # the ∞ Hz answer itself
        echo(f"sampled data: every sampling gap <= {h:g} s, delay <= {options.delay_s:g} s")
        rep = sampled_data_run(req.run_dir, q)
        out.append(StageReport(f"sampled-data {q.tag}", rep.computed, rep.skipped, rep.seconds,
                               rep.counts))
    return out


def _later_stages(req: CertifyRequest, system, bounds: str, reach_options,
                  options: CertifyOptions, echo: Echo, tag: str,
                  reports: list[StageReport]) -> None:
    """Stages 2-7 on the cells RUN holds (``CELLS_ALL``: every cell of the grid)."""
    cells = None if req.cells == CELLS_ALL else _with_regions(system, req.run_dir)
    hz = system.certify_bounds_hz
    echo(f"{tag}2/7 sound control bounds per cell (a {hz:g} Hz baseline run)"
         + (", the loosest cells refined" if _n_outputs(system) == 1 else ", per output"))
    reports.append(_bounds_stage("bounds", req, bounds, cells, reach_options, options.max_boxes,
                                 options.block_side, hz))
    if _n_outputs(system) > 1:
        echo(f"{tag}3/7 U proven from the bounds, per output")
        reports.append(_from_bounds_stage("u-from-bounds", req, [bounds], None, options,
                                          _later_hashes(req, options, None)))
        echo(f"{tag}4-7/7 skipped: refining and re-bloating U take one network output "
             f"(this controller has {_n_outputs(system)}); unproven cells stay unsafe")
        return
    loose = os.path.join(req.run_dir, LOOSE_DIR)
    reports.append(_loose_stage(req, bounds, loose, cells, reach_options, options, hz))
    base = [bounds] + ([loose] if _has_store(loose) else [])

    refined = os.path.join(req.run_dir, REFINED_DIR)
    keep = _later_hashes(req, options, base + [refined] if _has_store(refined) else None)
    echo(f"{tag}3/7 U proven from the bounds")
    reports.append(_from_bounds_stage("u-from-bounds", req, base, None, options, keep))

    echo(f"{tag}4/7 refine the bounds that keep cells unresolved, prove those cells again")
    reports.extend(_refine_stage(req, base, refined, reach_options, options,
                                 system.certify_bounds_hz))

    if options.checker:
        echo(f"{tag}5/7 checker re-bloat on the cells still unresolved")
        reports.append(_checker_stage(req, system, options, echo))
    if options.sharpen_max_cells:
        echo(f"{tag}6/7 sharpen the cells that cost P1 from the same bounds (parts of the "
             "cell, the minimax model, regions shrunk to the reach sets)")
        reports.append(_sharpen_stage(req, options, base + ([refined] if _has_store(refined)
                                                            else []), echo))
    if options.tighten_max_cells:
        echo(f"{tag}7/7 tighten the cells that cost P1 (the checker's re-bloat, at most "
             f"{options.tighten_max_cells} cells)")
        reports.append(_tighten_stage(req, options, echo))


def _analysis_stage(req: CertifyRequest, system, pipeline_options, reach_options,
                    follow_verified: bool = True) -> StageReport:
    """Stage 1: the ∞ Hz pipeline on every cell, or frontier by frontier on the property's
    reachable cells (following the stored successors and, with ``follow_verified``, the
    verified ones: off for the single round of a violated property, so a rerun stays put)."""
    from dataclasses import replace

    from reach.passes import analysis
    from reach.passes.scaffold import RunRequest
    from reach.passes.reachable import run_reachable
    from reach.runner import make_executor

    t0 = time.perf_counter()
    base = RunRequest(
        network_path=req.network_path, run_dir=req.run_dir, workers=req.workers,
        system=req.system, grid_shape=tuple(req.grid_shape), scheduler=req.scheduler,
        recompute=req.recompute)

    def run_once(cells: list[int] | None, executor=None):
        with _own_options():
            return analysis.run(replace(base, cells=cells), pipeline_options, reach_options,
                                progress=req.progress, executor=executor)

    if req.cells == CELLS_ALL:
        rep = run_once(None)
        return StageReport("analysis", rep.computed, rep.skipped, time.perf_counter() - t0)
    with make_executor(req.workers, req.scheduler) as executor:     # one pool, every round
        computed, reached, _ = run_reachable(system, req.run_dir, system.step_s,
                                             lambda cells: run_once(cells, executor),
                                             follow_verified)
    return StageReport("analysis", computed, reached - computed, time.perf_counter() - t0,
                       {"reached": reached})


def _check_periods(options: CertifyOptions, system) -> None:
    """Every H + D of ``--max-period``/``--delay`` within one graph step (the sampled-data
    argument looks back at most one step); checked before any stage runs."""
    for h in options.max_periods_s:
        if h + options.delay_s > system.step_s:
            raise InputError(f"max period + delay = {h + options.delay_s:g} s must be at most "
                             f"one graph step, {system.step_s:g} s", where="--max-period/--delay",
                             fix=f"give periods and a delay summing to at most "
                             f"{system.step_s:g} s")


def _check_cells_mode(req: CertifyRequest, system) -> None:
    """``cells`` is all or reachable; reachable needs a time property; max_rounds >= 1."""
    if req.cells not in (CELLS_ALL, CELLS_REACHABLE):
        raise InputError(f"unknown cell set {req.cells!r}", where="--cells",
                         fix=f"give {CELLS_ALL} or {CELLS_REACHABLE}")
    if req.cells == CELLS_REACHABLE and system.time_property is None:
        raise InputError(f"--cells {CELLS_REACHABLE} needs a system with a time-window "
                         f"property; {system.name} has none", where="--cells",
                         fix=f"e.g. --cells {CELLS_ALL}")
    if not (isinstance(req.max_rounds, int) and req.max_rounds >= 1):
        raise InputError(f"max_rounds must be an integer >= 1, got {req.max_rounds!r}",
                         where="--max-rounds", fix="e.g. --max-rounds 10")


def _falsify_first(req: CertifyRequest, system, bounds: str,
                   echo: Echo) -> tuple[dict | None, dict | None]:
    """The property falsified with the ONNX network in the loop before any proof: (continuous
    controller, the bounds run's sampled one); (None, None) for a system without one."""
    from reach.results import property as prop_report

    if system.time_property is None:
        return None, None
    out = []
    for run_dir, period in ((req.run_dir, None), (bounds, 1.0 / system.certify_bounds_hz)):
        try:
            f = prop_report.falsify_for_run(system, req.network_path, period, run_dir=run_dir)
        except InputError:          # the period does not divide the horizon: no such check
            f = None
        if f is not None:
            echo(prop_report.format_falsification(system, f))
        out.append(f)
    return out[0], out[1]


def _record_falsification(run_dir: str, bounds: str,
                          falsified: tuple[dict | None, dict | None]) -> None:
    """Each falsification into the metadata of its run (once the run's store exists)."""
    from reach.results import property as prop_report
    from reach.store.run_store import STORE_FILE

    for folder, f in zip((run_dir, bounds), falsified):
        if f is not None and os.path.exists(os.path.join(folder, STORE_FILE)):
            prop_report.record(folder, f)


def _with_regions(system, run_dir: str) -> list[int]:
    """The cells RUN holds and every cell their regions γ meet: U is proven over γ from the
    bounds of the cells γ meets, so without those a cell at the edge of the reached set has
    no proof from the bounds (undecided) and costs a checker call."""
    import numpy as np

    from reach.base.cells import models_by_cell
    from reach.store.run_store import RunStore

    with RunStore.open(run_dir) as store:
        models = models_by_cell(store.cells(store.meta().get("options_hash")))
    out = set(models)
    for m in models.values():
        out.update(int(c) for c in system.grid.cells_touching(
            np.asarray(m["gamma"], dtype=float))[0])
    return sorted(out)


def _stored_cells(run_dir: str) -> list[int]:
    """The cells RUN holds with its current options."""
    from reach.base.cells import models_by_cell
    from reach.store.run_store import RunStore

    with RunStore.open(run_dir) as store:
        return sorted(models_by_cell(store.cells(store.meta().get("options_hash"))))


# -- stages -----------------------------------------------------------------------------------
def _bounds_stage(name: str, req: CertifyRequest, run_dir: str, cells: list[int] | None,
                  reach_options, max_boxes: int | None,
                  block_side: int | None = None, hz: float = 1.0) -> StageReport:
    """Sound control bounds of ``cells`` (None: all) into ``run_dir``: a run at ``hz`` (the
    bounds do not depend on it; its reach sets are the baseline's at that frequency);
    ``max_boxes`` and ``block_side`` (None: the bounds' defaults) are options of that run (its
    options hash)."""
    from reach.passes.scaffold import RunRequest
    from reach.base.options import ControlBoundsOptions
    from reach.base.options import FixedFrequencyOptions
    from reach.passes.fixed import run_fixed

    knobs = {k: v for k, v in (("max_boxes_per_cell", max_boxes), ("block_side", block_side))
             if v is not None}
    cb = ControlBoundsOptions(**knobs)
    t0 = time.perf_counter()
    with _own_options():
        rep = run_fixed(RunRequest(
            network_path=req.network_path, run_dir=run_dir, cells=cells, workers=req.workers,
            system=req.system, grid_shape=tuple(req.grid_shape), scheduler=req.scheduler,
            recompute=req.recompute), FixedFrequencyOptions(hz=hz), cb, reach_options,
            progress=req.progress)
    return StageReport(name, rep.computed, rep.skipped, time.perf_counter() - t0)


def _bounded_u_options(options: CertifyOptions):
    from reach.engine.proofs.bounded_u import BoundedUOptions

    return BoundedUOptions(gamma_retries=options.gamma_retries)


def _from_bounds_stage(name: str, req: CertifyRequest, bounds_runs: list[str],
                       cells: list[int] | None, options: CertifyOptions,
                       keep: frozenset[str]) -> StageReport:
    """U proven from ``bounds_runs`` for ``cells`` (None: all), keeping later stages' cells."""
    from reach.passes.from_bounds import verify_run_from_bounds

    rep = verify_run_from_bounds(req.run_dir, bounds_runs, cells, _bounded_u_options(options),
                                 req.workers, progress=req.progress, keep_hashes=keep,
                                 scheduler=req.scheduler)
    return StageReport(name, rep.computed, rep.skipped, rep.seconds, dict(rep.counts))


def _loose_stage(req: CertifyRequest, bounds: str, loose: str, cells: list[int] | None,
                 reach_options, options: CertifyOptions, hz: float = 1.0) -> StageReport:
    """Stage 2's second half: the loosest cells of the first bounds run (their bounds more
    than ``loose_margin_deg`` beyond the values seen there, both sides summed) get bounds with
    the refine budget into ``loose``, at most ``loose_max_cells``, the loosest first.

    Chosen from the first bounds run alone, which a rerun does not change, so a rerun makes
    the same choice (plus the cells the loose run already holds): nothing is redone or lost.
    Only tightness depends on the choice: every bounds run is sound on its own."""
    if not options.loose_max_cells:
        return StageReport("loose-bounds", 0, 0, 0.0, {"loose_cells": 0})
    excess = _excess(req, [bounds])
    wanted = set(excess) if cells is None else set(cells) & set(excess)
    need = [k for k in wanted if excess[k] > options.loose_margin_deg]
    if not need:
        return StageReport("loose-bounds", 0, 0, 0.0, {"loose_cells": 0})
    need = _loosest(excess, need, options.loose_max_cells, loose)
    rep = _bounds_stage("loose-bounds", req, loose, need, reach_options,
                        options.refine_max_boxes, options.block_side, hz)
    rep.detail = {"loose_cells": len(need), "margin_deg": options.loose_margin_deg}
    return rep


def _refine_stage(req: CertifyRequest, base: list[str], refined: str, reach_options,
                  options: CertifyOptions, hz: float = 1.0) -> list[StageReport]:
    """Refine the loose bounds of the unresolved cells' regions and prove those cells again.

    ``base``: the bounds runs stage 3 proved U from. The refined cells are chosen from the
    stage-3 result (the cells whose own bounds lie more than the margin beyond the network
    values seen there); on a rerun the choice is remade from the same stored results, so the
    refined run only gains cells it lacks."""
    from reach.passes.refine import cells_to_refine

    unresolved = _cells_with(req.run_dir, "cell-bounds", ("verified_unresolved", "undecided"))
    runs = base + ([refined] if _has_store(refined) else [])
    need, _ = cells_to_refine(req.run_dir, runs, options.refine_margin_deg)
    if options.refine_max_cells is not None and len(need) > options.refine_max_cells:
        need = _loosest(_excess(req, base), need, options.refine_max_cells, refined)
    if not unresolved and not need:
        return [StageReport("refine", 0, 0, 0.0, {"unresolved": 0})]
    out = []
    if need:
        out.append(_bounds_stage("refine-bounds", req, refined, need, reach_options,
                                 options.refine_max_boxes, options.block_side, hz))
    if _has_store(refined):
        keep = _later_hashes(req, options, None)
        cells = sorted(set(unresolved) | set(_cells_proven_with(req, options,
                                                                base + [refined])))
        out.append(_from_bounds_stage("refine-u", req, base + [refined], cells, options, keep))
    return out


def _excess(req: CertifyRequest, runs: list[str]) -> dict[int, float]:
    """Per cell of ``runs`` (intersected), how far its sound bounds exceed the values seen
    there, both sides summed (inf without seen values)."""
    from reach.passes.refine import seen_ranges
    from reach.store.run_store import RunStore
    from reach.store.bounds import merge_sound_bounds

    with RunStore.open(req.run_dir) as store:
        meta = store.meta()
    bounds, _ = merge_sound_bounds(runs, meta)
    seen = seen_ranges(runs)
    return {k: (seen[k][0] - lo) + (hi - seen[k][1]) if k in seen else float("inf")
            for k, (lo, hi) in bounds.items()}


def _loosest(excess: dict[int, float], cells: list[int], n: int, into: str) -> list[int]:
    """The n cells of ``cells`` whose bounds exceed the values seen there the most (ties:
    lower id; cells without bounds first).

    A rerun makes the same choice from the same stores, plus the cells the run ``into``
    already holds (they are done and cost nothing), so that run never loses a cell."""
    from reach.base.cells import models_by_cell
    from reach.store.run_store import RunStore

    chosen = sorted(cells, key=lambda k: (-excess.get(k, float("inf")), k))[:n]
    done = set()
    if _has_store(into):
        with RunStore.open(into) as st:
            done = set(models_by_cell(st.cells(st.meta().get("options_hash"))))
    return sorted(set(chosen) | (done & set(cells)))


def _has_store(run_dir: str) -> bool:
    """Whether a bounds run folder holds a store yet."""
    return os.path.exists(os.path.join(run_dir, "reach.sqlite"))


def _sharpen_stage(req: CertifyRequest, options: CertifyOptions, bounds_runs: list[str],
                   echo: Echo) -> StageReport:
    """Stage 6: more proofs from the bounds for the root cells of the P1 gap
    (:mod:`reach.passes.sharpen`)."""
    from reach.engine.proofs.sharpen_step import SharpenOptions
    from reach.passes.sharpen import sharpen_run

    rep = sharpen_run(req.run_dir, bounds_runs, options.sharpen_max_cells,
                      SharpenOptions(split=options.sharpen_split), req.workers,
                      progress=req.progress, scheduler=req.scheduler)
    return _gap_stage_report("sharpen", rep, {"sharpened": rep.sharpened,
                                              "no_proof": rep.no_proof},
                             f"{rep.sharpened} with fewer successors, {rep.no_proof} without a "
                             "sharpened proof", echo)


def _tighten_stage(req: CertifyRequest, options: CertifyOptions, echo: Echo) -> StageReport:
    """Stage 7: the checker's re-bloat on the root cells of the P1 gap (:mod:`reach.passes.tighten`)."""
    from reach.passes.tighten import tighten_run

    vo, po = _checker_options(options)
    rep = tighten_run(req.run_dir, options.tighten_max_cells, vo, po, req.workers,
                      progress=req.progress, scheduler=req.scheduler)
    return _gap_stage_report("tighten", rep, {"proven": rep.proven, "switched": rep.switched,
                                              "combined": rep.combined},
                             f"{rep.proven} proven, {rep.switched} switched to the checker's "
                             f"proof, {rep.combined} use both proofs' intersection", echo)


def _gap_stage_report(name: str, rep, own: dict, what: str, echo: Echo) -> StageReport:
    """The line and the report of a stage on the P1 gap's roots (sharpen, tighten): ``rep``
    has their shared fields, ``own`` and ``what`` the stage's own counts."""
    echo(f"   certified P1 {rep.p1_before_percent:.2f} % -> {rep.p1_after_percent:.2f} % "
         f"(sampled {rep.sampled_p1_percent:.2f} %): {rep.tried} cells tried now ({what}), "
         f"{rep.earlier} tried before, {rep.roots_left} roots left")
    detail = {"tried": rep.tried, **own, "rounds": rep.rounds, "roots_left": rep.roots_left,
              "p1_before_percent": round(rep.p1_before_percent, 4),
              "p1_after_percent": round(rep.p1_after_percent, 4),
              "sampled_p1_percent": round(rep.sampled_p1_percent, 4),
              "per_round": rep.per_round}
    return StageReport(name, rep.tried, rep.earlier, rep.seconds, detail)


def _checker_stage(req: CertifyRequest, system, options: CertifyOptions,
                   echo: Echo) -> StageReport:
    """The checker's re-bloat on the cells the bounds left unresolved or undecided.

    On a grid certified for P1 (every cell, no time-window property) only the cells that are
    safe on the sampled graph are tried, unless ``checker_all_cells``: a cell that leaves the
    grid or reaches such a cell through its *sampled* successors stays P1-unsafe with the
    checker's proof as well, whose U is re-bloated from the sampled one (it contains it, so
    its step reaches at least where the sampled one does). Leaving a cell out is sound either
    way (it keeps its unresolved status and counts as unsafe); it only saves the checker's
    minutes (paper grid: 47 of 51 cells, which moved neither P1 nor P2; BENCHMARKS.md).
    Cells tried by an earlier call are passed on so that they count as skipped."""
    from reach.passes.verify import verify_run

    vo, po = _checker_options(options)
    cells = _cells_with(req.run_dir, "cell-bounds", ("verified_unresolved", "undecided"))
    left_out = 0
    if req.cells == CELLS_ALL and system.time_property is None \
            and not options.checker_all_cells and cells:
        safe = _sampled_safe_mask(req.run_dir, system.grid.n_cells)
        kept = [k for k in cells if safe[k]]
        left_out = len(cells) - len(kept)
        cells = kept
        echo(f"   {left_out} unresolved cells left out (unsafe on the sampled graph, so no "
             "proof makes them P1-safe; --checker-all-cells tries them too)")
    cells += _cells_with(req.run_dir, "checker", None)     # done on an earlier call: skipped
    rep = verify_run(req.run_dir, sorted(set(cells)), vo, po, req.workers,
                     progress=req.progress, scheduler=req.scheduler)
    return StageReport("checker", rep.computed, rep.skipped, rep.seconds,
                       {**rep.counts, "left_out_sampled_unsafe": left_out})


def _sampled_safe_mask(run_dir: str, n_cells: int) -> np.ndarray:
    """P1 on the run's sampled graph: True where the cell is safe with the sampled U."""
    from reach.graph.cell_graph import safe_region
    from reach.store.run_store import RunStore
    from reach.graph.stored_graphs import sampled_and_certified_graphs

    with RunStore.open(run_dir) as store:
        models = models_by_cell(store.cells(store.meta()["options_hash"]))
    sampled, _ = sampled_and_certified_graphs(n_cells, models)
    return safe_region(sampled).safe_mask


# -- helpers ----------------------------------------------------------------------------------
@contextmanager
def _own_options() -> Iterator[None]:
    """A stage's folder holds cells of other options (an earlier `reach run` with other flags,
    or certify with another --max-boxes): the driver's refusal, with certify's fix.

    Why: certify passes the same options on every call (the ∞ Hz stage grows γ with the escape
    rule), so a resume never trips this; a folder made otherwise would silently go stale."""
    from reach.store.rerun_check import OtherOptions

    try:
        yield
    except OtherOptions as exc:
        raise InputError(exc.message, file=exc.file, where=exc.where,
                         fix="pass `reach certify --recompute` to recompute these cells with "
                         "certify's options (the others become stale), give another RUN folder, "
                         "or repeat the options of the earlier certify") from None


def _checker_options(options: CertifyOptions):
    from checker.options import VerifyOptions
    from reach.engine.proofs.verified_step import VerifyPassOptions

    budget = {} if options.checker_max_boxes is None else \
        {"bab_max_boxes": options.checker_max_boxes}
    return VerifyOptions(timeout_s=options.checker_timeout_s, **budget), VerifyPassOptions()


def _later_hashes(req: CertifyRequest, options: CertifyOptions,
                  refined_runs: list[str] | None) -> frozenset[str]:
    """Pass hashes of the stages after stage 3 (their cells are kept by an earlier stage)."""
    from reach.passes.checker_cells import pass_hash
    from reach.passes.from_bounds import pass_hash_for
    from reach.store.run_store import RunStore

    with RunStore.open(req.run_dir) as store:
        meta = store.meta()
    hashes = set()
    if options.checker or options.tighten_max_cells:
        vo, po = _checker_options(options)
        hashes.add(pass_hash(meta, vo, po))
    if refined_runs:
        hashes.add(pass_hash_for(meta, refined_runs, _bounded_u_options(options)))
    return frozenset(hashes)


def _record_proofs(req: CertifyRequest, options: CertifyOptions, bounds: str, loose: str,
                   refined: str) -> None:
    """Keep in the run's metadata which pass hash is which proof (``reach.results.certified`` reads it)."""
    from reach.passes.checker_cells import pass_hash
    from reach.passes.from_bounds import pass_hash_for
    from reach.store.run_store import RunStore

    with RunStore.open(req.run_dir) as store:
        meta = store.meta()
        bo = _bounded_u_options(options)
        proofs = {pass_hash_for(meta, [bounds], bo): "cell bounds"}
        base = [bounds]
        if _has_store(loose):
            base.append(loose)
            proofs[pass_hash_for(meta, base, bo)] = "cell bounds, loosest refined"
        if _has_store(refined):
            proofs[pass_hash_for(meta, base + [refined], bo)] = "refined cell bounds"
        if options.checker or options.tighten_max_cells:
            proofs[pass_hash(meta, *_checker_options(options))] = "checker"
        store.set_meta({"certify": {"proofs": proofs, "bounds_run": os.path.basename(bounds),
                                    "cells": req.cells,
                                    "loose_run": LOOSE_DIR, "refined_run": REFINED_DIR}})


def _cells_proven_with(req: CertifyRequest, options: CertifyOptions,
                       runs: list[str]) -> list[int]:
    """Cells already carrying the refine pass's fields (so a rerun counts them as done)."""
    from reach.passes.from_bounds import pass_hash_for
    from reach.store.run_store import RunStore

    with RunStore.open(req.run_dir) as store:
        meta = store.meta()
        digest = pass_hash_for(meta, runs, _bounded_u_options(options))
        return [cell_number(m["id"]) for m in store.cells(meta["options_hash"])
                if m.get("verified_hash") == digest]


def _cells_with(run_dir: str, method: str, statuses: tuple[str, ...] | None) -> list[int]:
    """Cells whose verified fields came from ``method`` (and have one of ``statuses``)."""
    from reach.store.run_store import RunStore

    with RunStore.open(run_dir) as store:
        meta = store.meta()
        return [cell_number(m["id"]) for m in store.cells(meta["options_hash"])
                if m.get("verified_method") == method
                and (statuses is None or m.get("verified_status") in statuses)]


def run_defaults(run_dir: str) -> dict:
    """The network, system, grid (and certify's cell set) an existing ∞ Hz run folder was made
    with ({} if none)."""
    from reach.store.run_store import STORE_FILE, RunStore

    if not os.path.isfile(os.path.join(run_dir, STORE_FILE)):
        return {}
    with RunStore.open(run_dir) as store:
        meta = store.meta()
    out = {k: meta[k] for k in ("system", "grid") if k in meta}
    if (meta.get("certify") or {}).get("cells"):
        out["cells"] = meta["certify"]["cells"]
    if meta.get("network") and os.path.isfile(meta["network"]):
        out["network"] = meta["network"]
    return out


def _check_existing_run(req: CertifyRequest) -> None:
    """An existing run folder must be an ∞ Hz run of this network and grid."""
    from reach.systems.inputs import file_sha256
    from reach.store.run_store import STORE_FILE, RunStore

    if os.path.exists(req.run_dir) and not os.path.isdir(req.run_dir):
        raise InputError("is a file, not a run folder", file=req.run_dir,
                         fix="give a folder (it is made if missing)")
    if not os.path.exists(os.path.join(req.run_dir, STORE_FILE)):
        return
    with RunStore.open(req.run_dir) as store:
        meta = store.meta()
    if meta.get("method") == "fixed-frequency":
        raise InputError("this folder holds a fixed-frequency run", file=req.run_dir,
                         fix="give an empty folder or an ∞ Hz `reach run` folder")
    sha = meta.get("network_sha256")
    if sha and sha != file_sha256(req.network_path):
        raise InputError(f"this run was made with another network ({meta.get('network')})",
                         file=req.run_dir, fix="pass that --network, or use another folder")
    if "grid" in meta and list(meta["grid"]) != list(req.grid_shape):
        raise InputError(f"this run has grid {'x'.join(map(str, meta['grid']))}, not "
                         f"{'x'.join(map(str, req.grid_shape))}", file=req.run_dir,
                         fix=f"pass --grid {'x'.join(map(str, meta['grid']))}, or use another "
                         "folder")
