"""`reach`: the continuous-time (∞ Hz) closed-loop analysis from the command line.

    reach run     [--network PATH] [--out RUN] [--cells SPEC] [--workers N] [--grid 128x128]
    reach show    RUN cell_K [--json]
    reach summary RUN [--json]
    reach verify  RUN [--cells SPEC] [--timeout S] [--workers N] [--json]

Front end only: parse, build options, call ``reach.pipeline``, print. A user error
(:class:`InputError`) is one line on stderr and exit status 2; anything else is a bug and keeps
its traceback.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import sys
from dataclasses import fields
from enum import Enum
from typing import Any

from checker.cli_args import OneLineParser
from reach.errors import InputError
from reach.options import PipelineOptions, option_help

__all__ = ["main"]

_EPILOG_RUN = """\
examples:
  reach run --network ../shared/taxinet/AllInOne.onnx --out runs/paper --workers 2
  reach run --network ../shared/taxinet/AllInOne.onnx --out runs/try --cells 8000-8063
  reach run --out runs/paper            # resume: cells already stored are skipped

cell SPEC: 'all', flat ids 'cell_<k>' with k = i*n_theta + j (i = p index, j = theta index,
0 = lowest), 'cell_<i>_<j>', plain numbers, ranges 'A-B' (inclusive), comma lists.
Results go to RUN/reach.sqlite one cell at a time, so a killed run resumes where it stopped.
A rerun with other options (or another network) is refused, naming what differs; add
--recompute to compute the cells with the new options (the others are then stale).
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
            g.add_argument(flag, dest=prefix + f.name, default=None,
                           type=lambda s: s.lower() in ("1", "true", "yes"),
                           help=f"{helps[f.name]} (default {default})")
        elif isinstance(default, (int, float, str)):
            g.add_argument(flag, dest=prefix + f.name, default=None, type=type(default),
                           help=f"{helps[f.name]} (default {default})")


def _build(cls: type, args: argparse.Namespace, prefix: str) -> Any:
    """Options dataclass from the flags that were given; bad values -> InputError."""
    values = {}
    for f in fields(cls):
        v = getattr(args, prefix + f.name, None)
        if v is not None:
            values[f.name] = type(f.default)(v) if isinstance(f.default, Enum) else v
    try:
        return cls(**values)
    except ValueError as exc:
        raise InputError(str(exc), where="options", fix="see `reach run --help`") from None


def _parser() -> argparse.ArgumentParser:
    from reach.algorithms.reachability import ReachOptions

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
    r.add_argument("--out", default="runs/reach", help="run folder (default runs/reach)")
    r.add_argument("--cells", default="all", help="cell SPEC (default all; see below)")
    r.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    r.add_argument("--grid", default="128x128", help="cells per state (default 128x128)")
    r.add_argument("--system", default="taxinet", help="registered system (default taxinet)")
    r.add_argument("--chunk-cells", type=int, default=32,
                   help="cells per batched network/reach call (default 32; results do not "
                   "depend on it)")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--recompute", action="store_true",
                   help="the run folder holds cells made with other options (or another "
                   "network): compute the requested cells with these, leaving the others stale "
                   "(without it such a rerun is refused and the differing options are named)")
    _add_dataclass_flags(r, PipelineOptions, "", set(), "linearization options (paper defaults)")
    _add_dataclass_flags(r, ReachOptions, "reach_", set(), "reach engine options (paper defaults)")
    from reach.report.cli_commands import add_run_flags, add_subcommands  # baseline (issue 5)
    add_run_flags(r)

    s = sub.add_parser("show", help="print one cell's model and successors",
                       description="Print a stored cell: box, gamma, slope [deg/m, deg/deg], "
                       "intercept [deg], U [deg], bloat, successors, leaves-grid flag, status.",
                       epilog="example: reach show runs/paper cell_8256 --json")
    s.add_argument("run", metavar="RUN", help="run folder")
    s.add_argument("cell", metavar="CELL", help="cell_<k> or cell_<i>_<j>")
    s.add_argument("--json", action="store_true", help="print the cell model JSON")

    m = sub.add_parser("summary", help="cells done, P1 safe %%, P2 result of a run",
                       description="P1: cells from which the loop provably never leaves the "
                       "grid, as %% of all cells (the paper: 84 %%). P2: cells reachable from "
                       "the initial set per 1 s step, until a fixpoint or 30 steps.",
                       epilog="example: reach summary runs/paper --json")
    m.add_argument("run", metavar="RUN", help="run folder")
    m.add_argument("--json", action="store_true", help="print JSON")
    from reach.verify_pass import add_parser as add_verify_parser   # verified-U pass
    add_verify_parser(sub)
    from reach.refine_list import add_parser as add_refine_parser   # what to refine next
    add_refine_parser(sub)
    add_subcommands(sub)          # table, plot, report, bounds-check (issue 5)
    return ap


def _cmd_run(args: argparse.Namespace) -> int:
    from reach import pipeline
    from reach.algorithms.reachability import ReachOptions
    from reach.systems.grid import parse_cell_spec

    options = _build(PipelineOptions, args, "")
    reach_options = _build(ReachOptions, args, "reach_")
    from reach.report.cli_commands import run_fixed_if_requested  # --hz F (issue 5)
    rc = run_fixed_if_requested(args, reach_options)
    if rc is not None:
        return rc
    grid_shape = _parse_grid(args.grid, args.system)
    system = pipeline.build_system(args.system, grid_shape)
    cells = parse_cell_spec(args.cells, system.grid)
    network = args.network or _default_network()
    req = pipeline.RunRequest(network_path=network, run_dir=args.out, cells=cells,
                              workers=args.workers, system=args.system, grid_shape=grid_shape,
                              chunk_cells=args.chunk_cells, recompute=args.recompute)
    rep = pipeline.run(req, options, reach_options, progress=not args.no_progress)
    print(f"{rep.computed} cells computed, {rep.skipped} already stored, "
          f"{rep.seconds:.1f} s, {rep.evaluations} network evaluations -> {args.out}")
    return 0


def _cmd_show(args: argparse.Namespace) -> int:
    from reach import pipeline
    from reach.store import RunStore
    from reach.systems.grid import parse_cell_id

    with RunStore.open(args.run) as store:
        meta = store.meta()
        system = pipeline.build_system(meta.get("system", "taxinet"),
                                       tuple(meta.get("grid", (128, 128))))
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
    p1, p2 = s["p1"], s["p2"]
    print(f"run {s['run']}: {s['system']} on {'x'.join(map(str, s['grid']))}, "
          f"{s['cells_done']}/{s['cells_total']} cells done "
          f"({s['unresolved']} unresolved, {s['leaves_grid']} leave the grid"
          + (f", {s['cells_stale']} stale" if s["cells_stale"] else "") + ")")
    note = "" if p1["complete"] else "  (incomplete run: missing cells count as unsafe)"
    print(f"P1: {p1['safe_cells']} safe cells = {p1['safe_percent']:.2f} % "
          f"(paper: {p1['paper_safe_percent']:.0f} %){note}")
    conv = (f"converged at step {p2['converged_step']}" if p2["converged"]
            else f"not converged within {p2['steps']} steps")
    unsafe = (f"; reaches an unsafe cell at step {p2['first_unsafe_step']}"
              if p2["reaches_unsafe"] else "; never reaches an unsafe cell")
    print(f"P2: from {p2['initial_box']}: {conv}{unsafe}{note}")
    print(f"    cells per step: {p2['cells_per_step']}")
    if s.get("verified"):                          # P1/P2 on the verified-U graph
        from reach.verify_pass import format_verified
        print("\n".join(format_verified(s["verified"])))
    return 0


def _cmd_verify(args: argparse.Namespace) -> int:
    from reach.verify_pass import cmd_verify

    return cmd_verify(args)


def _cmd_refine_list(args: argparse.Namespace) -> int:
    from reach.refine_list import cmd_refine_list
    return cmd_refine_list(args)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the `reach` console script."""
    args = _parser().parse_args(argv)
    from reach.report.cli_commands import COMMANDS as _BASELINE  # table, plot, report, ...
    try:
        return {"run": _cmd_run, "show": _cmd_show, "summary": _cmd_summary,
                "verify": _cmd_verify, "refine-list": _cmd_refine_list,
                **_BASELINE}[args.command](args)
    except InputError as exc:
        print(f"reach: error: {exc.one_line()}", file=sys.stderr)
        return 2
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
