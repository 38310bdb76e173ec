"""`reach`: the continuous-time (∞ Hz) closed-loop analysis from the command line.

    reach run     [--network PATH] [--out RUN] [--cells SPEC] [--grid 128x128] [--hz F]
                  [--workers N | --scheduler ADDRESS|local:N]
    reach show    RUN cell_K [--json]
    reach summary RUN [--json]
    reach verify  RUN [--cells SPEC] [--timeout S] [--workers N | --scheduler ...] [--json]
    reach property RUN [RUN ...] [--json] [--plot FILE.png]
    reach table|plot|report|gap|bounds-check|bounds-compare|refine-list ...

The one front end of ``reach``: every subcommand's flags are parsed here or in the front-end
modules it registers (``reach.cli_verify``, ``reach.report.cli_commands``,
``reach.refine_list``); drivers and report modules never parse flags. :func:`main` is the one
error boundary: a user error (:class:`InputError`) is one line on stderr and exit status 2, a
failed engine (:class:`SolverError`, e.g. workers that keep dying) one line and exit 1, Ctrl-C
exit 130 with the stored cells kept; anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import sys
from dataclasses import fields, replace
from enum import Enum
from typing import Any

from checker.cli_args import OneLineParser, add_executor_flags
from reach.errors import InputError, SolverError
from reach.options import PipelineOptions, option_help

from reach.cli_verify import cmd_verify
from reach.cli_verify import add_parser as add_verify_parser
from reach.report.cli_commands import add_subcommands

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


def _add_dataclass_flags(p: argparse.ArgumentParser, cls: type, prefix: str, skip: set[str],
                         title: str) -> None:
    """One --flag per option field, help from the field's metadata (one registry)."""
    g = p.add_argument_group(title)
    helps = option_help(cls)
    for f in fields(cls):
        if f.name in skip:
            continue
        default = f.default
        flag = "--" + (prefix + f.name).replace("_", "-")   # --reach-step-s, not --reach_step-s
        if isinstance(default, Enum):
            g.add_argument(flag, dest=prefix + f.name, default=None,
                           choices=[m.value for m in type(default)],
                           help=f"{helps[f.name]} (default {default.value})")
        elif isinstance(default, bool):
            g.add_argument(flag, dest=prefix + f.name, default=None, type=_parse_bool,
                           help=f"{helps[f.name]} (default {default})")
        elif isinstance(default, (int, float, str)):
            g.add_argument(flag, dest=prefix + f.name, default=None, type=type(default),
                           help=f"{helps[f.name]} (default {default})")


def _parse_bool(text: str) -> bool:
    """true/false, yes/no, 1/0 (any case); anything else is a usage error, never a silent no."""
    t = text.strip().lower()
    if t in ("1", "true", "yes"):
        return True
    if t in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def _build(cls: type, args: argparse.Namespace, prefix: str,
           defaults: dict | None = None) -> Any:
    """Options dataclass from the flags that were given (over ``defaults``); bad values ->
    InputError."""
    values = dict(defaults or {})
    for f in fields(cls):
        v = getattr(args, prefix + f.name, None)
        if v is not None:
            values[f.name] = type(f.default)(v) if isinstance(f.default, Enum) else v
    try:
        return cls(**values)
    except ValueError as exc:
        raise InputError(str(exc), where="options", fix="see `reach run --help`") from None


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


# the ControlBoundsOptions flags of `reach run --hz F`: (dest, option field, type, help); one
# table for the parser and for the options built from it
_CB_FLAGS: tuple[tuple[str, str, type, str], ...] = (
    ("cb_tolerance", "tolerance_deg", float,
     "sound mode: stop refining when bound - best sample <= this [deg] (default 0.05)"),
    ("cb_samples", "samples_per_cell", int,
     "random samples per cell, plus the 16 corners (default 256)"),
    ("cb_max_boxes", "max_boxes_per_cell", int,
     "sound mode: branch-and-bound budget per cell and direction (a block of n cells shares "
     "2n x this for both directions); the bound stays sound, only wider (default 500)"),
    ("cb_stuck_splits", "stuck_splits", int,
     "sound mode: splits in a row that do not narrow a box's gap (by 10 %%) before it is "
     "bisected along its widest dimension instead of the gradient's (default 2; 1 bisects "
     "after a single such split; 2 gives tighter bounds for the same budget on AllInOne.onnx, "
     "see `python -m perf.run_all --only branching_rule`)"),
    ("cb_block_side", "block_side", int,
     "sound mode, compiled engine: cells per state of the aligned blocks that share one "
     "branch-and-bound tree, each cell still getting its own bound from the leaves' linear "
     "CROWN bounds (default 2 = 2x2 blocks; 1 = a tree per cell)"),
    ("cb_alpha_leaves", "alpha_leaves", int,
     "sound mode, compiled engine: once a block tree's budget is spent, its open leaves of "
     "largest gap, up to this many per cell and side, get their output bound re-optimised by "
     "alpha-CROWN (the lower ReLU slopes; every slope in [0, 1] is valid; default 50, "
     "0 = none)"),
    ("cb_alpha_steps", "alpha_steps", int,
     "sound mode: Adam steps of that alpha-CROWN pass per leaf (default 10; 0 = none)"),
    ("cb_float_safety", "float_safety", float,
     "sound mode: factor (>= 1) on the derived float32 rounding bound that each bound is "
     "pushed out by (default 4; part of the run's options)"),
)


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
    for dest, _field, kind, text in _CB_FLAGS:
        g.add_argument("--" + dest.replace("_", "-"), dest=dest, type=kind, default=None,
                       help=text)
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
    from reach.algorithms.control_bounds import ControlBoundsMode, ControlBoundsOptions
    from reach.algorithms.fixed_frequency import FixedFrequencyOptions
    from reach.fixed_pipeline import run_fixed

    cbv: dict[str, Any] = {"mode": ControlBoundsMode(args.control_bounds)}
    cbv.update({name: getattr(args, dest) for dest, name, _kind, _text in _CB_FLAGS
                if getattr(args, dest, None) is not None})
    try:
        cb = ControlBoundsOptions(**cbv)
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
    from reach.algorithms.reach_options import ReachOptions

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
    r.add_argument("--system", default="taxinet", help="registered system (default taxinet)")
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
    _add_dataclass_flags(r, PipelineOptions, "", set(), "linearization options (paper defaults)")
    _add_dataclass_flags(r, ReachOptions, "reach_", set(), "reach engine options (paper defaults)")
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
    from reach.cli_refine import add_parser as add_refine_parser   # what to refine next
    add_refine_parser(sub)
    from reach.report.property_cli import add_parser as add_property_parser  # time property
    add_property_parser(sub)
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
    from reach.certify import CertifyOptions

    d = CertifyOptions()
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
    c.add_argument("--gamma-retries", type=int, default=d.gamma_retries,
                   help=f"gamma growths towards the escape with a proven U (default "
                   f"{d.gamma_retries})")
    c.add_argument("--max-boxes", type=int, default=d.max_boxes,
                   help="branch-and-bound budget per cell and side of the first bounds run "
                   f"(default {d.max_boxes}; the loosest cells then get --refine-max-boxes)")
    c.add_argument("--block-side", type=int, default=None,
                   help="cells per state of the blocks that share one bounds tree, both bounds "
                   "runs (default: that of `reach run --hz 1`, 2; 1 = a tree per cell, tighter "
                   "on large cells such as the 32 x 32 grid's)")
    c.add_argument("--refine-max-boxes", type=int, default=d.refine_max_boxes,
                   help=f"the same for the refined cells (default {d.refine_max_boxes})")
    c.add_argument("--refine-max-cells", type=int, default=None,
                   help="refine at most this many cells, those whose bounds exceed the values "
                   "seen the most (default: every cell that needs it)")
    c.add_argument("--refine-margin", type=float, default=d.refine_margin_deg,
                   help="how far (in the network output's unit: TaxiNet deg, the pendulum "
                   "N·m) a cell's bounds may exceed the values seen before it is refined "
                   f"(default {d.refine_margin_deg})")
    c.add_argument("--loose-margin", type=float, default=d.loose_margin_deg,
                   help="stage 2: a cell whose bounds exceed the values seen there by more than "
                   "this (both sides summed, the output's unit) is loose and gets the refine "
                   f"budget before any U is proven (default {d.loose_margin_deg})")
    c.add_argument("--loose-max-cells", type=int, default=d.loose_max_cells,
                   help="stage 2: refine at most this many loose cells, the loosest first "
                   f"(default {d.loose_max_cells}, 0 = off)")
    c.add_argument("--checker-timeout", type=float, default=d.checker_timeout_s,
                   help=f"checker seconds per side of U (default {d.checker_timeout_s:g})")
    c.add_argument("--no-checker", action="store_true",
                   help="skip the checker stages (5, and 7 whatever --tighten-max-cells says)")
    c.add_argument("--checker-all-cells", action="store_true",
                   help="stage 5: also the unresolved cells that are unsafe on the sampled "
                   "graph (by default left out: no proof makes them P1-safe; systems with a "
                   "time-window property always get every cell)")
    c.add_argument("--sharpen-max-cells", type=int, default=d.sharpen_max_cells,
                   help="stage 6: at most this many cells that cost the certified P1 get more "
                   "proofs from the bounds, in all (counting earlier calls; default "
                   f"{d.sharpen_max_cells}, 0 = off)")
    c.add_argument("--sharpen-split", type=int, default=d.sharpen_split,
                   help="stage 6: parts per state a sharpened cell is split into, each reached "
                   f"on its own (default {d.sharpen_split}; 1 = the whole cell)")
    c.add_argument("--tighten-max-cells", type=int, default=d.tighten_max_cells,
                   help="stage 7: at most this many cells that cost the certified P1 get the "
                   "checker's re-bloat, in all (counting earlier calls; default "
                   f"{d.tighten_max_cells}, 0 = off)")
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


def _cmd_certify(args: argparse.Namespace) -> int:
    from reach import pipeline
    from reach.certify import CertifyOptions, CertifyRequest, certify, run_defaults

    known = run_defaults(args.run)
    system = args.system or known.get("system", "taxinet")
    grid_shape = _parse_grid(args.grid, system) if args.grid else tuple(known["grid"]) \
        if "grid" in known else system_and_grid(system, None)[1]
    system_and_grid(system, "x".join(map(str, grid_shape)))     # the one-line errors
    network = args.network or known.get("network") or _default_network()
    from reach.runner import check_workers
    check_workers(args.workers)
    options = CertifyOptions(gamma_retries=args.gamma_retries, max_boxes=args.max_boxes,
                             block_side=args.block_side,
                             refine_max_boxes=args.refine_max_boxes,
                             refine_max_cells=args.refine_max_cells,
                             refine_margin_deg=args.refine_margin,
                             loose_margin_deg=args.loose_margin,
                             loose_max_cells=args.loose_max_cells,
                             checker_timeout_s=args.checker_timeout, checker=not args.no_checker,
                             checker_all_cells=args.checker_all_cells,
                             sharpen_max_cells=args.sharpen_max_cells,
                             sharpen_split=args.sharpen_split,
                             tighten_max_cells=0 if args.no_checker else args.tighten_max_cells)
    req = CertifyRequest(run_dir=args.run, network_path=network,
                         system=system, grid_shape=grid_shape, workers=args.workers,
                         scheduler=args.scheduler, progress=not args.no_progress,
                         recompute=args.recompute, cells=args.cells or known.get("cells", "all"),
                         max_rounds=args.max_rounds)
    echo = (lambda s: None) if args.json else (lambda s: print(f"== {s}", flush=True))
    stages = certify(req, options=options, echo=echo)
    s = pipeline.summarize(args.run)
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
        from reach.report.property import format_property
        print("the bounds run (" + os.path.basename(held["run"]) + "), controller held:")
        print("\n".join("  " + line for line in format_property(held)))
    return 0


def _bounds_run_property(run: str, system_name: str) -> dict | None:
    """The property's answer on certify's bounds run (a sampled controller), if it has one."""
    from reach.certify import bounds_dir_name
    from reach.run_inputs import build_system
    from reach.systems import SYSTEMS

    system = build_system(system_name, SYSTEMS[system_name]().default_cells or (128, 128))
    folder = os.path.join(run, bounds_dir_name(system))
    if system.time_property is None or not os.path.exists(os.path.join(folder, "reach.sqlite")):
        return None
    from reach.report.property import property_summary
    return {"run": folder, **property_summary(folder)}


def _run_request(args: argparse.Namespace, system: Any, grid_shape: tuple[int, ...],
                 chunk_cells: int | None = None) -> Any:
    """The RunRequest of `reach run`'s flags (``--cells reachable``: no cells yet, the run
    sets them frontier by frontier)."""
    from reach.pipeline import RunRequest
    from reach.reachable_run import REACHABLE
    from reach.systems.grid import parse_cell_spec

    cells = [] if args.cells.strip() == REACHABLE else parse_cell_spec(args.cells, system.grid)
    extra = {} if chunk_cells is None else {"chunk_cells": chunk_cells}
    return RunRequest(network_path=args.network or _default_network(), run_dir=args.out,
                      cells=cells, workers=args.workers, system=args.system,
                      grid_shape=grid_shape, scheduler=args.scheduler,
                      recompute=args.recompute, **extra)


def _cmd_run(args: argparse.Namespace) -> int:
    from reach import pipeline
    from reach.algorithms.reach_options import ReachOptions

    reach_options = _build(ReachOptions, args, "reach_")
    hz = parse_hz(getattr(args, "hz", "inf"))
    if args.out is None:
        args.out = default_run_dir(args.network or _default_network(),
                                   system_and_grid(args.system, args.grid)[1], hz)
    if not math.isinf(hz):
        return _run_fixed(args, hz, reach_options)
    system, grid_shape = system_and_grid(args.system, args.grid)
    options = _build(PipelineOptions, args, "", system.pipeline_defaults())
    req = _run_request(args, system, grid_shape, args.chunk_cells)
    rep = _run_cells(args, system, req, None, lambda r, ex: pipeline.run(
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
    ``--cells reachable``: frontier by frontier (:mod:`reach.reachable_run`) on one executor
    for all rounds, its line printed here and None returned; else the report."""
    from reach.reachable_run import REACHABLE, run_reachable
    from reach.report import property as prop_report     # falsify before any proof
    from reach.run_inputs import load_controller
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
    from reach.run_inputs import build_system
    from reach.systems import SYSTEMS

    if name not in SYSTEMS:
        build_system(name, ())                        # the one-line unknown-system error
    if grid_text is None:
        grid_text = "x".join(map(str, SYSTEMS[name]().default_cells or (128, 128)))
    shape = _parse_grid(grid_text, name)
    return build_system(name, shape), shape


def _cmd_show(args: argparse.Namespace) -> int:
    from reach.run_inputs import build_system
    from reach.store import RunStore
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
    from reach import pipeline

    s = pipeline.summarize(args.run)
    if args.json:
        print(json.dumps(s, indent=1))
        return 0
    _print_summary(s)
    return 0


def _print_summary(s: dict) -> None:
    """``reach summary``'s text: the certified figures first when the run has proofs."""
    p1, p2 = s["p1"], s["p2"]
    print(f"run {s['run']}: {s['system']} on {'x'.join(map(str, s['grid']))}, "
          f"{s['cells_done']}/{s['cells_total']} cells done "
          f"({s['unresolved']} unresolved, {s['leaves_grid']} leave the grid"
          + (f", {s['cells_stale']} stale" if s["cells_stale"] else "") + ")")
    note = "" if p1["complete"] else "  (incomplete run: missing cells count as unsafe)"
    if s.get("certified"):
        from reach.certified import format_certified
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
    if s.get("verified"):                          # P1/P2 on the verified-U graph
        from reach.summary import format_verified
        print("\n".join(format_verified(s["verified"])))
    if s.get("property"):                          # the system's time-window property
        from reach.report.property import format_property
        print("\n".join(format_property(s["property"])))


def _cmd_refine_list(args: argparse.Namespace) -> int:
    from reach.cli_refine import cmd_refine_list
    return cmd_refine_list(args)


def _cmd_property(args: argparse.Namespace) -> int:
    from reach.report.property_cli import cmd_property
    return cmd_property(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `reach` console script."""
    args = _parser().parse_args(argv)
    from reach.report.cli_commands import COMMANDS as _BASELINE  # table, plot, report, ...
    try:
        return {"run": _cmd_run, "show": _cmd_show, "summary": _cmd_summary,
                "certify": _cmd_certify, "verify": cmd_verify, "refine-list": _cmd_refine_list,
                "property": _cmd_property,
                **_BASELINE}[args.command](args)
    except InputError as exc:
        print(f"reach: error: {exc.one_line()}", file=sys.stderr)
        return 2
    except SolverError as exc:
        print(f"reach: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # the reader (e.g. `| head`) closed stdout: not an error of ours; keep Python from
        # printing a second traceback when it flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:                 # disk full, permissions: the system's words, one line
        from checker.errors import os_error_input
        print(f"reach: error: {os_error_input(exc).one_line()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("reach: interrupted (stored cells are kept; run again to resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
