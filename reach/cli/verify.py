"""`reach verify`: the subcommand's flags and how they become a pass (front end only).

Registered by :mod:`reach.cli.main` (the one entry point and error boundary). Two passes: the
checker's (:func:`reach.passes.verify.verify_run`) and the cell-bounds one
(:func:`reach.passes.from_bounds.verify_run_from_bounds`, ``--u-from-bounds``), optionally
followed by the checker on what the bounds left (``--checker-fallback``).
"""
from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING, Any

from checker.cli_args import add_executor_flags
from checker.errors import InputError

if TYPE_CHECKING:      # the engine loads when a pass runs, not for `reach --help`
    from checker.options import VerifyOptions
    from reach.engine.proofs.verified_step import VerifyPassOptions
    from reach.passes.scaffold import VerifyReport

__all__ = ["add_parser", "cmd_verify"]

_EPILOG = """\
examples:
  reach verify runs/paper --cells 8000-8063 --timeout 60 --workers 2
  reach verify runs/paper              # resume: cells verified with these options are skipped
  reach summary runs/paper             # adds P1/P2 on the verified graph
  reach verify runs/paper --u-from-bounds runs/sound/hz1 --workers 2   # no verifier queries
  reach verify runs/paper --scheduler tcp://head:8786   # on a Dask cluster (README)

Per cell: the stored model's query over gamma x latents (checker), re-bloat U (x1.1) after each
onnxruntime-confirmed counterexample until both sides hold; then, if U grew, the sound reach step
again with the verified U. TIMEOUT/UNKNOWN: nothing is claimed and the cell is unsafe in the
verified graph. Results go into each cell's model (`reach show RUN cell_K --json`).

--u-from-bounds: U over gamma from the sound per-cell control bounds of a fixed-frequency run
(interval arithmetic over the cells gamma touches), then the same reach step; when that reach set
leaves gamma, gamma grows towards the escape (--gamma-retries) with U recomputed for it;
--checker-fallback then gives the cells still unresolved to the checker pass. `reach
refine-list` names the cells whose bounds to refine first.
"""


def add_parser(sub: Any) -> None:
    """Register the ``verify`` subcommand on ``reach``'s subparsers."""
    v = sub.add_parser("verify", help="verify (re-bloat) every cell's U with checker",
                       description="The paper's '∞ with verified U': make each stored cell's "
                       "residual bound U sound over gamma x latents.", epilog=_EPILOG,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    v.add_argument("run", metavar="RUN", help="run folder made by `reach run`")
    v.add_argument("--cells", default="all", help="cell SPEC (default all stored cells)")
    v.add_argument("--timeout", type=float, default=60.0,
                   help="seconds per verifier query (one side of U; default 60)")
    add_executor_flags(v)
    v.add_argument("--growth", type=float, default=1.1, help="U growth factor (default 1.1)")
    v.add_argument("--max-rounds", type=int, default=20, help="re-bloat rounds (default 20)")
    v.add_argument("--undecided-retries", type=int, default=2,
                   help="after a timeout, widen U and verify again this many times (default 2)")
    v.add_argument("--undecided-widen", type=float, default=1.2,
                   help="factor on U's half-width before such a retry (default 1.2)")
    v.add_argument("--u-from-bounds", dest="u_from_bounds", default=None, metavar="BOUNDS_RUN",
                   action="append",
                   help="instead of checker queries, take each cell's U from the sound control "
                   "bounds stored by BOUNDS_RUN (a `reach run --hz F --control-bounds sound` of "
                   "the same network and grid): sound by interval arithmetic over the cells "
                   "gamma touches, no verifier call (see reach/engine/proofs/bounded_u.py); give "
                   "it again with a run refined on some cells (e.g. `--cb-max-boxes 8000 "
                   "--cells ...`) to use the per-cell intersection")
    v.add_argument("--gamma-retries", dest="gamma_retries", type=int, default=3,
                   help="with --u-from-bounds: times gamma grows towards the escape when the "
                   "reach set with the sound U leaves it (default 3)")
    v.add_argument("--checker-fallback", dest="checker_fallback", action="store_true",
                   help="with --u-from-bounds: then run the checker pass (the options above) "
                   "on the cells the cell bounds left verified_unresolved or undecided; a "
                   "rerun keeps the checker's results")
    v.add_argument("--check-unsafe", action="store_true",
                   help="also check cells already unsafe in the sampled graph")
    v.add_argument("--no-progress", action="store_true", help="no progress bar")
    v.add_argument("--json", action="store_true", help="print the report as JSON")


def cmd_verify(args: argparse.Namespace) -> int:
    """Run the ``verify`` subcommand; 0 on success."""
    from reach.passes.verify import verify_run

    if args.u_from_bounds:
        return _cmd_verify_from_bounds(args)
    if getattr(args, "checker_fallback", False):
        raise InputError("--checker-fallback needs --u-from-bounds", where="--checker-fallback",
                         fix="add --u-from-bounds BOUNDS_RUN, or drop the flag")
    vo, po = _checker_options(args)
    rep = verify_run(args.run, _cells_arg(args), vo, po, args.workers,
                     progress=not args.no_progress, scheduler=args.scheduler)
    _print_report(args, rep)
    return 0


def _checker_options(args: argparse.Namespace) -> tuple[VerifyOptions, VerifyPassOptions]:
    """The checker pass's options from the command line."""
    from checker.options import VerifyOptions
    from reach.engine.proofs.verified_step import VerifyPassOptions

    try:
        vo = VerifyOptions(timeout_s=args.timeout)
    except Exception as exc:     # checker.errors.InputError
        raise InputError(getattr(exc, "message", str(exc)), where="--timeout",
                         fix="give a number of seconds > 0") from None
    po = VerifyPassOptions(growth=args.growth, max_rounds=args.max_rounds,
                           skip_unsafe=not args.check_unsafe,
                           undecided_retries=args.undecided_retries,
                           undecided_widen=args.undecided_widen)
    return vo, po


def _cells_arg(args: argparse.Namespace) -> list[int] | None:
    """--cells as flat ids (None = all stored cells)."""
    from reach.systems.registry import build_system
    from reach.store.run_store import RunStore
    from reach.systems.grid import parse_cell_spec

    if args.cells == "all":
        return None
    with RunStore.open(args.run) as store:
        meta = store.meta()
    grid = build_system(meta.get("system", "taxinet"), tuple(meta.get("grid", (128, 128))))
    return parse_cell_spec(args.cells, grid.grid)


def _cmd_verify_from_bounds(args: argparse.Namespace) -> int:
    """``reach verify RUN --u-from-bounds BOUNDS_RUN``."""
    from reach.engine.proofs.bounded_u import BoundedUOptions
    from reach.passes.from_bounds import verify_run_from_bounds
    from reach.store.run_store import RunStore
    from reach.passes.checker_cells import pass_hash

    po = BoundedUOptions(gamma_retries=args.gamma_retries, skip_unsafe=not args.check_unsafe)
    cells = _cells_arg(args)
    keep: frozenset[str] = frozenset()
    if args.checker_fallback:              # a rerun must not overwrite the checker's results
        vo, pc = _checker_options(args)
        with RunStore.open(args.run) as store:
            keep = frozenset({pass_hash(store.meta(), vo, pc)})
    rep = verify_run_from_bounds(args.run, args.u_from_bounds, cells, po, args.workers,
                                 progress=not args.no_progress, keep_hashes=keep,
                                 scheduler=args.scheduler)
    if not args.checker_fallback:
        _print_report(args, rep)
        return 0
    _print_report(args, rep, _checker_fallback(args, cells, vo, pc, keep))
    return 0


def _checker_fallback(args: argparse.Namespace, cells: list[int] | None, vo: VerifyOptions,
                      pc: VerifyPassOptions, keep: frozenset[str]) -> VerifyReport:
    """The checker pass on the cells the cell bounds left unresolved or undecided (and on
    those it already did, ``keep``, which it then skips as done)."""
    from reach.base.verdicts import VerifiedStatus
    from reach.base.cells import models_by_cell
    from reach.store.run_store import RunStore
    from reach.passes.verify import verify_run

    with RunStore.open(args.run) as store:
        meta = store.meta()
        models = models_by_cell(store.cells(meta["options_hash"]))
    wanted = sorted(models) if cells is None else cells
    left = {k for k in wanted if models[k].get("verified_method") == "cell-bounds"
            and models[k].get("verified_status") in (VerifiedStatus.VERIFIED_UNRESOLVED.value,
                                                     VerifiedStatus.UNDECIDED.value)}
    left |= {k for k in wanted if models[k].get("verified_hash") in keep}
    return verify_run(args.run, sorted(left), vo, pc, args.workers,
                      progress=not args.no_progress, scheduler=args.scheduler)


def _report_dict(rep: VerifyReport) -> dict:
    return {"computed": rep.computed, "skipped": rep.skipped, "seconds": rep.seconds,
            "counts": rep.counts, "grew": rep.grew, "broken": rep.broken}


def _report_line(rep: VerifyReport) -> str:
    return (f"{rep.computed} cells verified, {rep.skipped} already done, {rep.seconds:.1f} s: "
            + ", ".join(f"{n} {s}" for s, n in rep.counts.items())
            + f"; sampled U broken by a counterexample in {rep.broken}, U grew in {rep.grew}")


def _print_report(args: argparse.Namespace, rep: VerifyReport,
                  fallback: VerifyReport | None = None) -> None:
    """The pass's report (and the checker fallback's), as text or JSON."""
    if args.json:
        out = _report_dict(rep)
        if fallback is not None:
            out = {"cell_bounds": out, "checker_fallback": _report_dict(fallback)}
        print(json.dumps(out, indent=1))
        return
    if fallback is None:
        print(_report_line(rep))
        return
    print("cell bounds: " + _report_line(rep))
    print("checker fallback: " + _report_line(fallback))
