"""`reach`: the continuous-time (∞ Hz) closed-loop analysis from the command line.

    reach run     [--network PATH] [--out RUN] [--cells SPEC] [--grid 128x128] [--hz F]
                  [--workers N | --scheduler ADDRESS|local:N]
    reach show    RUN cell_K [--json]
    reach summary RUN [--json]
    reach verify  RUN [--cells SPEC] [--timeout S] [--workers N | --scheduler ...] [--json]
    reach property RUN [RUN ...] [--json] [--plot FILE.png]
    reach systems [--json]
    reach falsify --system NAME --network PATH [--hz F] [--json]
    reach table|plot|report|gap|bounds-check|bounds-compare|refine-list ...

The one front end of ``reach``: every subcommand's flags are parsed here or in the front-end
modules it registers (``reach.cli.verify``, ``reach.cli.report``, ``reach.cli.refine``,
``reach.cli.property``, ``reach.cli.systems``, ``reach.cli.falsify``); passes and report modules never parse flags. :func:`main` runs every
subcommand inside the project's one error boundary (:func:`checker.cli_boundary.run_cli`): a
user error (:class:`InputError`) is one line on stderr and exit status 2, a failed engine
(:class:`SolverError`, e.g. workers that keep dying) one line and exit 1, Ctrl-C exit 130 with
the stored cells kept; anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from dataclasses import replace
from typing import Any

from checker.cli_args import OneLineParser, add_executor_flags
from checker.cli_boundary import run_cli
from reach.cli.flags import add_option_flags, options_from_flags
from checker.errors import InputError
from reach.base.options import PipelineOptions

from reach.cli.verify import cmd_verify
from reach.cli.verify import add_parser as add_verify_parser
from reach.cli.report import add_subcommands

__all__ = ["default_run_dir", "main", "parse_hz"]

_EPILOG_RUN = """\
examples:
  reach run --grid 32x32        # embedded network, all cores -> runs/taxinet_default-32x32
  reach run --network ../shared/taxinet/AllInOne.onnx --out runs/paper --workers 2
  reach run --network ../shared/taxinet/AllInOne.onnx --out runs/try --cells 8000-8063
  reach run --network ../shared/taxinet/AllInOne.onnx --out runs/paper   # resume: stored
                                # cells are skipped

cell SPEC: 'all', 'reachable' (a system with a time-window property: only the cells its
forward graph reaches, computed step by step; docs/single_pendulum.md), flat ids 'cell_<k>'
with k = i*n_theta + j (i = p index, j = theta index, 0 = lowest), 'cell_<i>_<j>', plain
numbers, ranges 'A-B' (inclusive), comma lists.
Results go to RUN/reach.sqlite one chunk of cells per transaction, so a killed run resumes
where it stopped. A rerun with other options (or another network) is refused, naming what
differs; add --recompute to compute the cells with the new options (the others are then stale).
One run per folder at a time (a second is refused). --workers N: local processes (default all
cores); --scheduler tcp://HOST:8786 or local:N: a Dask cluster instead (README: running on a
cluster).
"""


def _default_network() -> str:
    """The embedded default network, or an InputError saying what to pass instead."""
    try:
        from reach.default_net import default_network_path
        path = default_network_path()
    except ImportError:
        path = ""
    if path and os.path.exists(path):
        return path
    raise InputError("no default network is installed", where="--network",
                     fix="pass --network ../shared/taxinet/AllInOne.onnx")


def default_run_dir(network: str, grid_shape: tuple[int, ...], hz: float = math.inf) -> str:
    """Where `reach run` writes without --out: runs/<network stem>-<grid>[-<F>hz].

    One folder per network, grid and frequency, so a second run of another network or grid
    gets its own folder instead of being refused by the first one's store."""
    stem = os.path.basename(network)
    for ext in (".gz", ".onnx"):
        stem = stem[: -len(ext)] if stem.endswith(ext) else stem
    name = f"{stem}-{'x'.join(str(n) for n in grid_shape)}"
    return os.path.join("runs", name if math.isinf(hz) else f"{name}-{hz:g}hz")


def _parse_grid(text: str, system: str = "taxinet") -> tuple[int, ...]:
    """'128x128' -> (128, 128); one size per state of ``system``, within memory (grid_check)."""
    from reach.systems.grid_check import check_grid_shape
    t = text.strip()
    if not re.fullmatch(r"[0-9]{1,18}(x[0-9]{1,18})*", t, flags=re.ASCII) or \
            any(int(v) < 1 for v in t.split("x")):
        raise InputError(f"bad grid {text[:40]!r}", where="--grid",
                         fix="write e.g. --grid 128x128")
    shape = tuple(int(v) for v in t.split("x"))
    check_grid_shape(system, shape)
    return shape


def parse_hz(text: str) -> float:
    """'10' -> 10.0, 'inf' / '∞' -> math.inf; InputError for anything not > 0."""
    t = str(text).strip().lower()
    if t in ("inf", "infinity", "∞"):
        return math.inf
    try:
        v = float(t)
    except ValueError:
        v = float("nan")
    if not (v > 0):
        raise InputError(f"bad frequency {text!r}", where="--hz",
                         fix="give a number > 0 (e.g. --hz 10) or --hz inf")
    return v


def _add_hz_flags(run_parser: argparse.ArgumentParser) -> None:
    """--hz and the control-bound flags of `reach run`."""
    g = run_parser.add_argument_group(
        "fixed-frequency baseline (--hz F): the network is read every 1/F s and its output "
        "held; per cell the held value lies in the cell's control interval")
    g.add_argument("--hz", default="inf",
                   help="control frequency F > 0 in Hz, or 'inf' (default) for the "
                   "continuous-time method")
    g.add_argument("--control-bounds", dest="control_bounds", choices=["sound", "sampled"],
                   default="sound",
                   help="control interval per cell: 'sound' = checker bounds refined by input "
                   "branch and bound (default), 'sampled' = the paper's min/max of samples "
                   "(UNSOUND, for comparison)")
    from reach.base.options import ControlBoundsOptions
    add_option_flags(g, ControlBoundsOptions, prefix="cb_", flagged_only=True)
    g.add_argument("--cb-engine", dest="cb_engine", choices=("auto", "numpy"), default="auto",
                   help="sound mode: bound engine; 'auto' = compiled CROWN (numba) on plain "
                   "Gemm/Relu chains, numpy otherwise; 'numpy' = always numpy, a tree per cell "
                   "and no bounds handed from box to half (slower, a little looser: the "
                   "reference the compiled kernel is tested against). Not part of the run's "
                   "options: both are sound")
    g.add_argument("--control-bounds-from", dest="control_bounds_from", default=None,
                   metavar="RUN", help="reuse the control bounds stored by another --hz run of "
                   "the same network, grid and control-bound options (they do not depend on F)")


def _run_fixed(args: argparse.Namespace, hz: float, reach_options: Any) -> int:
    """`reach run --hz F` (finite F)."""
    from reach.base.options import ControlBoundsMode, ControlBoundsOptions
    from reach.base.options import FixedFrequencyOptions
    from reach.passes.fixed import run_fixed

    cb = options_from_flags(ControlBoundsOptions, args, "cb_",
                            {"mode": ControlBoundsMode(args.control_bounds)}, flagged_only=True)
    try:
        ff = FixedFrequencyOptions(hz=hz)
    except ValueError as exc:
        raise InputError(str(exc), where="options", fix="see `reach run --help`") from None
    system, grid_shape = system_and_grid(args.system, args.grid)
    chunk = {} if args.chunk_cells is None else {"chunk_cells": args.chunk_cells}
    if chunk and args.chunk_cells < 1:
        raise InputError(f"--chunk-cells must be >= 1, got {args.chunk_cells}",
                         where="--chunk-cells", fix="e.g. --chunk-cells 64")
    rep = _run_cells(args, system, _run_request(args, system, grid_shape), ff.period_s,
                     lambda r, ex: run_fixed(r, ff, cb, reach_options, **chunk,
                                             progress=not getattr(args, "no_progress", False),
                                             bounds_from=getattr(args, "control_bounds_from",
                                                                 None),
                                             engine=getattr(args, "cb_engine", "auto"),
                                             executor=ex),
                     f"{hz:g} Hz: ")
    if rep is None:
        return 0
    label = "SAMPLED control bounds (unsound)" if cb.mode is ControlBoundsMode.SAMPLED else \
        "sound control bounds"
    print(f"{hz:g} Hz, {label}: {rep.computed} cells computed, {rep.skipped} already stored, "
          f"{rep.seconds:.1f} s -> {args.out}")
    return 0


def _parser() -> argparse.ArgumentParser:
    from reach.base.reach_options import ReachOptions

    ap = OneLineParser(
        prog="reach", description="Continuous-time (∞ Hz) verification of a neural-network "
        "control loop: per grid cell a local linear model of the network, sound one-step "
        "reachability, the cell graph and its properties P1 (safe cells) and P2 (forward reach).")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    r = sub.add_parser("run", help="compute (or resume) the cells of a run",
                       description="Simulate, linearize and reach every requested cell; store "
                       "each one in RUN/reach.sqlite.", epilog=_EPILOG_RUN,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--network", help="controller ONNX (default: the embedded default network)")
    r.add_argument("--out", default=None, help="run folder (default runs/<network stem>-<grid>, "
                   "e.g. runs/taxinet_default-128x128; with --hz F runs/<stem>-<grid>-<F>hz)")
    r.add_argument("--cells", default="all", help="cell SPEC (default all; see below)")
    r.add_argument("--grid", default=None,
                   help="cells per state (default: the system's, 128x128 for taxinet)")
    r.add_argument("--system", default="taxinet", help="registered system (default taxinet; "
                   "`reach systems` lists them)")
    r.add_argument("--chunk-cells", type=int, default=None,
                   help="cells per batched network/reach call (default 32; 64 with --hz F, "
                   "whose 2 x 2 blocks of cells share a tree within a chunk; results do not "
                   "depend on it)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--recompute", action="store_true",
                   help="the run folder holds cells made with other options (or another "
                   "network): compute the requested cells with these, leaving the others stale "
                   "(without it such a rerun is refused and the differing options are named)")
    add_executor_flags(r)
    add_option_flags(r.add_argument_group("linearization options (paper defaults)"),
                     PipelineOptions)
    add_option_flags(r.add_argument_group("reach engine options (paper defaults)"), ReachOptions,
                     prefix="reach_")
    _add_hz_flags(r)

    s = sub.add_parser("show", help="print one cell's model and successors",
                       description="Print a stored cell: box, gamma, slope [deg/m, deg/deg], "
                       "intercept [deg], U [deg], bloat, successors, leaves-grid flag, status.",
                       epilog="example: reach show runs/paper cell_8256 --json")
    s.add_argument("run", metavar="RUN", help="run folder")
    s.add_argument("cell", metavar="CELL", help="cell_<k> or cell_<i>_<j>")
    s.add_argument("--json", action="store_true", help="print the cell model JSON")

    m = sub.add_parser("summary", help="cells done, P1 safe %%, P2 result of a run",
                       description="P1: cells from which the loop provably never leaves the "
                       "grid, as % of all cells (the paper: 84 %). P2: cells reachable from "
                       "the initial set per 1 s step, until a fixpoint or 30 steps.",
                       epilog="example: reach summary runs/paper --json")
    m.add_argument("run", metavar="RUN", help="run folder")
    m.add_argument("--json", action="store_true", help="print JSON")
    _add_certify_parser(sub)
    add_verify_parser(sub)        # verified-U passes
    from reach.cli.refine import add_parser as add_refine_parser   # what to refine next
    add_refine_parser(sub)
    from reach.cli.property import add_parser as add_property_parser  # time property
    add_property_parser(sub)
    from reach.cli.systems import add_parser as add_systems_parser    # the registered systems
    add_systems_parser(sub)
    from reach.cli.falsify import add_parser as add_falsify_parser    # the search alone
    add_falsify_parser(sub)
    add_subcommands(sub)          # table, plot, report, gap, bounds-check, bounds-compare
    return ap


_EPILOG_CERTIFY = """\
examples:
  reach certify runs/cert --grid 32x32 --workers 2          # the embedded default network
  reach certify runs/paper-cert --network ../shared/taxinet/AllInOne.onnx --workers 2
  reach certify runs/cert                                     # resume: finished work is kept
  reach summary runs/cert                                     # certified P1/P2 first
  reach certify runs/sp --system single_pendulum --network ../shared/archcomp/single_pendulum.onnx
      --grid 22x18 --cells reachable          # (one line) the property's cells; bounds at 20 Hz

Stages (each resumable; a rerun redoes nothing): 1 the continuous-time analysis (sampled U,
gamma grows with the escape rule), 2 sound control bounds per cell (RUN/bounds-1hz, also a
complete 1 Hz baseline run; at the system's certify_bounds_hz: the pendulum's RUN/bounds-20hz,
its 0.05 s held controller), then the loosest cells' bounds (more than --loose-margin beyond the
values seen there) refined with --refine-max-boxes (RUN/bounds-loose), 3 U proven from the
bounds over gamma, gamma grown towards the escape when the proven U's set leaves it, 4 the
bounds that keep cells unresolved refined with a larger budget (RUN/bounds-refined) and those
cells proven again, 5 the checker's re-bloat
(onnxruntime-confirmed counterexamples, U grown until it holds) on the cells still unresolved,
6 the cells that cost the certified P1 (safe with the sampled U, unsafe certified, where the
loss starts) get more proofs from the same bounds: the cell in --sharpen-split parts per state,
the minimax model, regions shrunk to the reach sets; they keep the successors all proofs share
(proof e.g. cell-lines+sharpened), in rounds, at most --sharpen-max-cells in all, 7 the
checker's re-bloat on the cells that still cost P1, most cells unlocked first, in rounds, at
most --tighten-max-cells in all: such a cell keeps both proofs and, when both are usable, uses
the intersection of their successors (method e.g. cell-lines+checker), else the better one.

A cell is certified when U is proven over gamma x latents and the sound reach step with it stays
in gamma; every other cell is unsafe, with its reason: unresolved, leaves_grid,
left_gamma_with_proven_U, undecided, no_proof. An existing RUN must be a `reach run` folder
of the same network and grid; one made with other options (certify grows gamma with the escape
rule) is refused, naming them, unless --recompute is given.

A system with a time-window property (the pendulum's) is falsified first, with the ONNX network
in the loop, continuous and held; a continuous-time property already violated gets no proof
effort (said so), the cells are certified all the same. `reach summary RUN --json` then carries
"property" (answer, counterexample or proof details).
"""


def _add_certify_parser(sub: Any) -> None:
    """Register ``certify``."""
    from reach.certify.workflow import CertifyOptions

    c = sub.add_parser("certify", help="the certified analysis in one command (every cell "
                       "proven or unsafe with its reason)",
                       description="Chain the continuous-time analysis, sound cell bounds, U "
                       "proven from them, refinement and the checker's re-bloat, so that every "
                       "cell counted safe has a proven U and a sound reach step.",
                       epilog=_EPILOG_CERTIFY, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("run", metavar="RUN", help="run folder (made if missing; an existing `reach "
                   "run` folder is continued)")
    c.add_argument("--network", help="controller ONNX (default: the existing run's, else the "
                   "embedded default network)")
    c.add_argument("--grid", default=None,
                   help="cells per state (default: the existing run's, else the system's)")
    c.add_argument("--system", default=None,
                   help="registered system (default: the existing run's, else taxinet)")
    add_executor_flags(c)
    add_option_flags(c, CertifyOptions)
    c.add_argument("--recompute", action="store_true",
                   help="RUN (or its bounds folders) holds cells made with other options, e.g. "
                   "an earlier `reach run` without the escape rule: compute the cells with "
                   "certify's options, leaving the others stale (without it this is refused "
                   "and the differing options are named)")
    c.add_argument("--cells", default=None, choices=("all", "reachable"),
                   help="all: every cell of the grid (default: the existing run's, else all); "
                   "reachable: only the cells the "
                   "system's time-window property reaches, stages repeated while the verified "
                   "successors reach new cells (one round if the property is already violated)")
    c.add_argument("--max-rounds", type=int, default=10,
                   help="--cells reachable: at most this many rounds (default 10)")
    c.add_argument("--no-progress", action="store_true", help="no progress bars")
    c.add_argument("--json", action="store_true", help="print the stages and the summary as JSON")
    _add_chain_flags(c)


def _add_chain_flags(c: argparse.ArgumentParser) -> None:
    """The set chain's flags (systems with a box property: the ARCH-COMP tora, unicycle,
    double pendulums)."""
    g = c.add_argument_group(
        "set chain (systems whose property is a box: tora, unicycle, double_pendulum_*)",
        "these systems are proven by a chain of linear models from the initial box, each "
        "proven over a region that follows the reach set (docs/tora.md)")
    g.add_argument("--hz", default=None, help="the controller sampled every 1/F s and held "
                   "(the competition's: tora 1, unicycle 5, double pendulums 20 / 50); "
                   "default: the controller acting continuously")
    g.add_argument("--link", type=float, default=None, metavar="S",
                   help="continuous links of S seconds (default: the system's, e.g. tora 0.1)")
    g.add_argument("--split", type=int, default=None, metavar="K",
                   help="the initial box in K parts per state (default: the system's)")
    g.add_argument("--max-pieces", type=int, default=256, metavar="N",
                   help="at most N pieces, the splits of failed links included (default 256)")
    g.add_argument("--max-seconds", type=float, default=3600.0, metavar="S",
                   help="wall budget of the chain (default 3600); out of it: unknown")


def _chain_options(args: argparse.Namespace) -> Any:
    """The ChainOptions of certify's flags."""
    from reach.passes.set_chain import ChainOptions
    return ChainOptions(link_s=args.link, split=args.split, max_pieces=args.max_pieces,
                        max_seconds=args.max_seconds)


def _cmd_certify(args: argparse.Namespace) -> int:
    from reach.certify.workflow import CertifyOptions, CertifyRequest, certify, run_defaults
    from reach.results.summary import run_summary

    known = run_defaults(args.run)
    system = args.system or known.get("system", "taxinet")
    grid_shape = _parse_grid(args.grid, system) if args.grid else tuple(known["grid"]) \
        if "grid" in known else system_and_grid(system, None)[1]
    system_and_grid(system, "x".join(map(str, grid_shape)))     # the one-line errors
    network = args.network or known.get("network") or _default_network()
    from reach.runner import check_workers
    check_workers(args.workers)
    options = options_from_flags(CertifyOptions, args, fix="see `reach certify --help`")
    if not options.checker:                 # --no-checker: stage 7 is the checker's too
        options = replace(options, tighten_max_cells=0)
    req = CertifyRequest(run_dir=args.run, network_path=network,
                         system=system, grid_shape=grid_shape, workers=args.workers,
                         scheduler=args.scheduler, progress=not args.no_progress,
                         recompute=args.recompute, cells=args.cells or known.get("cells", "all"),
                         max_rounds=args.max_rounds,
                         hz=None if args.hz is None else parse_hz(args.hz),
                         chain_options=_chain_options(args))
    echo = (lambda s: None) if args.json else (lambda s: print(f"== {s}", flush=True))
    stages = certify(req, options=options, echo=echo)
    s = run_summary(args.run)
    held = _bounds_run_property(args.run, system) if req.cells == "all" else None
    if args.json:
        print(json.dumps({"stages": [vars(st) for st in stages], "summary": s,
                          **({"bounds_run_property": held} if held else {})}, indent=1))
        return 0
    for st in stages:
        detail = ", ".join(f"{n} {k}" for k, n in st.detail.items()
                           if n and not isinstance(n, (list, dict)))
        print(f"-- {st.name}: {st.computed} computed, {st.skipped} kept, {st.seconds:.0f} s"
              + (f" ({detail})" if detail else ""))
    _print_summary(s)
    if held:
        from reach.results.property import format_property
        print("the bounds run (" + os.path.basename(held["run"]) + "), controller held:")
        print("\n".join("  " + line for line in format_property(held)))
    return 0


def _bounds_run_property(run: str, system_name: str) -> dict | None:
    """The property's answer on certify's bounds run (a sampled controller), if it has one."""
    from reach.certify.workflow import bounds_dir_name
    from reach.systems.registry import build_system
    from reach.systems import SYSTEMS

    system = build_system(system_name, SYSTEMS[system_name]().default_cells or (128, 128))
    folder = os.path.join(run, bounds_dir_name(system))
    if system.time_property is None or not os.path.exists(os.path.join(folder, "reach.sqlite")):
        return None
    from reach.results.property import property_summary
    return {"run": folder, **property_summary(folder)}


def _run_request(args: argparse.Namespace, system: Any, grid_shape: tuple[int, ...],
                 chunk_cells: int | None = None) -> Any:
    """The RunRequest of `reach run`'s flags (``--cells reachable``: no cells yet, the run
    sets them frontier by frontier)."""
    from reach.passes.scaffold import RunRequest
    from reach.passes.reachable import REACHABLE
    from reach.systems.grid import parse_cell_spec

    cells = [] if args.cells.strip() == REACHABLE else parse_cell_spec(args.cells, system.grid)
    extra = {} if chunk_cells is None else {"chunk_cells": chunk_cells}
    return RunRequest(network_path=args.network or _default_network(), run_dir=args.out,
                      cells=cells, workers=args.workers, system=args.system,
                      grid_shape=grid_shape, scheduler=args.scheduler,
                      recompute=args.recompute, **extra)


def _cmd_run(args: argparse.Namespace) -> int:
    from reach.base.reach_options import ReachOptions
    from reach.passes import analysis

    reach_options = options_from_flags(ReachOptions, args, "reach_")
    hz = parse_hz(getattr(args, "hz", "inf"))
    if args.out is None:
        args.out = default_run_dir(args.network or _default_network(),
                                   system_and_grid(args.system, args.grid)[1], hz)
    if not math.isinf(hz):
        return _run_fixed(args, hz, reach_options)
    system, grid_shape = system_and_grid(args.system, args.grid)
    options = options_from_flags(PipelineOptions, args, "", system.pipeline_defaults())
    req = _run_request(args, system, grid_shape, args.chunk_cells)
    rep = _run_cells(args, system, req, None, lambda r, ex: analysis.run(
        r, options, reach_options, progress=not args.no_progress, executor=ex), "")
    if rep is None:
        return 0
    print(f"{rep.computed} cells computed, {rep.skipped} already stored, "
          f"{rep.seconds:.1f} s, {rep.evaluations} network evaluations -> {args.out}")
    return 0


def _run_cells(args: argparse.Namespace, system: Any, req: Any, period_s: float | None,
               run_once: Any, label: str) -> Any:
    """Run ``req`` with ``run_once(req, executor)`` (the ∞ Hz or the fixed-frequency driver;
    executor None: the driver's own), the system's time-window property falsified first
    (``period_s`` None = the continuous controller) and the result stored with the run.
    ``--cells reachable``: frontier by frontier (:mod:`reach.passes.reachable`) on one executor
    for all rounds, its line printed here and None returned; else the report."""
    from reach.passes.reachable import REACHABLE, run_reachable
    from reach.results import property as prop_report     # falsify before any proof
    from reach.systems.inputs import load_controller
    from reach.runner import check_scheduler, check_workers, make_executor

    check_workers(req.workers)                  # the one-line errors before any simulation
    check_scheduler(req.scheduler)
    falsified = None
    if system.time_property is not None:
        load_controller(req.network_path, system)       # the one-line error before onnxruntime
        falsified = prop_report.falsify_for_run(system, req.network_path, period_s,
                                                run_dir=args.out)
        print(prop_report.format_falsification(system, falsified))
    if args.cells.strip() != REACHABLE:
        rep = run_once(req, None)
        prop_report.record(args.out, falsified)
        return rep
    step = system.step_s if period_s is None else period_s
    with make_executor(req.workers, req.scheduler) as executor:
        done, reached, sec = run_reachable(
            system, args.out, step, lambda todo: run_once(replace(req, cells=todo), executor))
    prop_report.record(args.out, falsified)
    print(f"{label}{done} cells computed, {reached} reached by the property's graph, "
          f"{sec:.1f} s -> {args.out}")
    return None


def system_and_grid(name: str, grid_text: str | None) -> tuple[Any, tuple[int, ...]]:
    """The registered system on ``--grid`` (None: the system's default grid)."""
    from reach.systems.registry import build_system
    from reach.systems import SYSTEMS

    if name not in SYSTEMS:
        build_system(name, ())                        # the one-line unknown-system error
    if grid_text is None:
        grid_text = "x".join(map(str, SYSTEMS[name]().default_cells or (128, 128)))
    shape = _parse_grid(grid_text, name)
    return build_system(name, shape), shape


def _cmd_show(args: argparse.Namespace) -> int:
    from reach.systems.registry import build_system
    from reach.store.run_store import RunStore
    from reach.systems.grid import parse_cell_id

    with RunStore.open(args.run, read_only=True) as store:
        meta = store.meta()
        system = build_system(meta.get("system", "taxinet"), tuple(meta.get("grid", (128, 128))))
        k = parse_cell_id(args.cell, system.grid)
        model = store.cell(k)
    if args.json:
        print(json.dumps(model, indent=1))
        return 0
    units = [f"{s.name} [{s.unit}]" for s in system.states]
    rng = lambda b: " x ".join(f"[{lo:.6g}, {hi:.6g}]" for lo, hi in b)  # noqa: E731
    out_unit = system.contract.output_unit
    print(f"{model['id']}  index {model['index']}  status {model['status']}")
    print(f"  box      {rng(model['box'])}   ({' x '.join(units)})")
    if model["slope"] is None:                     # an unresolved cell without a model
        print("  model    none")
    else:
        terms = " ".join(f"{a:+.6g}*{s.name}" for a, s in zip(model["slope"], system.states))
        print(f"  gamma    {rng(model['gamma'])}   (bloat {model['bloat']:.4g})")
        print(f"  model    {system.contract.output_name} = {terms} {model['intercept']:+.6g} + u,"
              f"  u in [{model['U'][0]:.6g}, {model['U'][1]:.6g}] {out_unit}")
    print(f"  successors ({len(model['successors'])}): {' '.join(model['successors'])}")
    print(f"  leaves grid: {'yes' if model['leaves_grid'] else 'no'}")
    if model.get("verified_status"):               # fields of `reach verify`
        vu = model.get("verified_U")
        print(f"  verified: {model['verified_status']}, U = "
              + (f"[{vu[0]:.6g}, {vu[1]:.6g}] {out_unit}" if vu else "none (nothing claimed)")
              + f", {len(model.get('verified_successors') or [])} verified successors, leaves "
              f"grid: {'yes' if model.get('verified_leaves_grid') else 'no'}")
    return 0


def _cmd_summary(args: argparse.Namespace) -> int:
    from reach.results.summary import run_summary

    s = run_summary(args.run)
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    _print_summary(s)
    return 0


def _print_summary(s: dict) -> None:
    """``reach summary``'s text: the certified figures first when the run has proofs."""
    if s.get("method") == "set-chain":             # no cells: the property is the answer
        from reach.results.property import format_property
        print(f"run {s['run']}: {s['system']}, answered by a set chain from the initial box")
        print("\n".join(format_property(s["property"])))
        return
    p1, p2 = s["p1"], s["p2"]
    print(f"run {s['run']}: {s['system']} on {'x'.join(map(str, s['grid']))}, "
          f"{s['cells_done']}/{s['cells_total']} cells done "
          f"({s['unresolved']} unresolved, {s['leaves_grid']} leave the grid"
          + (f", {s['cells_stale']} stale" if s["cells_stale"] else "") + ")")
    note = "" if p1["complete"] else "  (incomplete run: missing cells count as unsafe)"
    if s.get("certified"):
        from reach.results.certified import format_certified
        print("\n".join(format_certified(s["certified"], p1["safe_percent"])))
    label = "P1 (sampled U, unsound)" if s.get("certified") else "P1"
    paper = "" if p1["paper_safe_percent"] is None else \
        f" (paper: {p1['paper_safe_percent']:.0f} %)"
    print(f"{label}: {p1['safe_cells']} safe cells = {p1['safe_percent']:.2f} %{paper}{note}")
    conv = (f"converged at step {p2['converged_step']}" if p2["converged"]
            else f"not converged within {p2['steps']} steps")
    unsafe = (f"; reaches an unsafe cell at step {p2['first_unsafe_step']}"
              if p2["reaches_unsafe"] else "; never reaches an unsafe cell")
    print(f"{'P2 (sampled U, unsound)' if s.get('certified') else 'P2'}: from "
          f"{p2['initial_box']}: {conv}{unsafe}{note}")
    print(f"    cells per step: {p2['cells_per_step']}")
    if s.get("sampled_data"):                      # certified P1/P2 against the period
        from reach.results.sampled_data import format_sampled_data
        print("\n".join(format_sampled_data(s["sampled_data"])))
    if s.get("verified"):                          # P1/P2 on the verified-U graph
        from reach.results.summary import format_verified
        print("\n".join(format_verified(s["verified"])))
    if s.get("property"):                          # the system's time-window property
        from reach.results.property import format_property
        print("\n".join(format_property(s["property"])))


def _cmd_refine_list(args: argparse.Namespace) -> int:
    from reach.cli.refine import cmd_refine_list
    return cmd_refine_list(args)


def _cmd_property(args: argparse.Namespace) -> int:
    from reach.cli.property import cmd_property
    return cmd_property(args)


def _cmd_falsify(args: argparse.Namespace) -> int:
    from reach.cli.falsify import cmd_falsify
    return cmd_falsify(args, None if args.hz is None else parse_hz(args.hz))


def _cmd_systems(args: argparse.Namespace) -> int:
    from reach.cli.systems import cmd_systems
    return cmd_systems(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `reach` console script."""
    args = _parser().parse_args(argv)
    from reach.cli.report import COMMANDS as _BASELINE  # table, plot, report, ...
    command = {"run": _cmd_run, "show": _cmd_show, "summary": _cmd_summary,
               "certify": _cmd_certify, "verify": cmd_verify, "refine-list": _cmd_refine_list,
               "property": _cmd_property, "systems": _cmd_systems,
               "falsify": _cmd_falsify, **_BASELINE}[args.command]
    return run_cli("reach", lambda: command(args),
                   "interrupted (stored cells are kept; run again to resume)")


if __name__ == "__main__":
    sys.exit(main())
