"""`reach verify RUN`: the "∞ with verified U" pass over a stored run, and its graph summary.

Front-end-side driver (it touches the store; the per-cell work is
``reach.algorithms.verified_step.verify_cell``). For each requested cell it reads the stored
model, verifies/re-bloats U with ``checker`` and writes the verified fields
(``verified_U``, ``verified_status``, ``verified_successors``, ``verified_leaves_grid``, ...)
into that cell's model JSON with ``RunStore.update_cell`` (one transaction per cell, from this
process only). Resumable: a cell whose ``verified_hash`` equals this pass's hash (run options
hash + verifier options + pass options) is skipped; ``--workers N`` farms cells to processes.

The verified graph (:func:`verified_graph`) uses only verified successors; a cell is unsafe in
it unless its status is ``verified`` and it does not leave the grid. Cells without verified
fields of the current hash count as unsafe, so a partial pass gives a sound (smaller) P1.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import multiprocessing as mp
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Iterator

from checker.options import VerifyOptions
from reach.algorithms.graph import CellGraph, forward_reach, initial_cells, safe_region
from reach.algorithms.reachability import ReachOptions
from reach.algorithms.verified_step import VerifiedStatus, VerifyPassOptions, verify_cell
from reach.errors import InputError
from reach.options import GraphOptions
from reach.store import RunStore
from reach.worker_exit import exit_with_parent

__all__ = ["VerifyReport", "pass_hash", "select_cells", "verify_run", "verified_graph",
           "verified_summary", "add_parser", "cmd_verify"]


@dataclass(frozen=True)
class VerifyReport:
    """What one ``verify_run`` call did, and the outcome counts of the cells it computed."""

    computed: int
    skipped: int
    seconds: float
    counts: dict[str, int]
    grew: int
    broken: int


def pass_hash(meta: dict, verify_options: VerifyOptions, options: VerifyPassOptions) -> str:
    """Hash of everything a cell's verified fields depend on."""
    vo = {k: getattr(verify_options, k) for k in VerifyOptions.help_texts()}
    blob = json.dumps([meta.get("options_hash"), meta.get("network_sha256"), vo,
                       options.to_dict()], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# -- worker side ------------------------------------------------------------------------------
_W: dict[str, Any] = {}


def _init(meta: dict, verify_options: VerifyOptions, options: VerifyPassOptions) -> None:
    """Load system, network and options once per process (one thread: the machine is shared)."""
    exit_with_parent()
    from reach.pipeline import build_system, load_controller

    system = build_system(meta["system"], tuple(meta["grid"]))
    _W.update(system=system, network=load_controller(meta["network"], system),
              verify_options=verify_options, options=options,
              reach_options=ReachOptions(**meta.get("reach_options", {})))


def _work(item: tuple[int, dict]) -> Any:
    """One cell: its VerifiedCell."""
    k, model = item
    return verify_cell(_W["system"], _W["network"], k, model, _W["verify_options"],
                       _W["reach_options"], _W["options"])


# -- parent side ------------------------------------------------------------------------------
def verify_run(run_dir: str, cells: list[int] | None, verify_options: VerifyOptions,
               options: VerifyPassOptions | None = None, workers: int = 1,
               progress: bool = True) -> VerifyReport:
    """Verify (or resume verifying) U of the requested stored cells of a run."""
    options = options or VerifyPassOptions()
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}", where="--workers",
                         fix="e.g. --workers 2")
    t0 = time.perf_counter()
    with RunStore.open(run_dir) as store:
        meta = store.meta()
        if "options_hash" not in meta:
            raise InputError("the run has no metadata yet", file=store.path,
                             fix="run `reach run --out RUN` first")
        digest = pass_hash(meta, verify_options, options)
        models, wanted, todo = select_cells(store, meta, cells, digest)
        counts: dict[str, int] = {s.value: 0 for s in VerifiedStatus}
        grew = broken = 0
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="cell", desc="verify", disable=not progress)
        init = (meta, verify_options, options)
        items = [(k, models[k]) for k in todo]
        try:
            if workers == 1:
                _init(*init)
                results: Iterator = map(_work, items)
                grew, broken = _drain(results, store, digest, counts, bar)
            else:
                os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # one BLAS thread each
                os.environ.setdefault("OMP_NUM_THREADS", "1")
                # non-daemonic workers (ProcessPoolExecutor): the checker forks MILP children
                ctx = mp.get_context("spawn")
                with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init,
                                         initargs=init) as pool:
                    futures = [pool.submit(_work, it) for it in items]
                    grew, broken = _drain((f.result() for f in as_completed(futures)), store,
                                          digest, counts, bar)
        finally:
            bar.close()
    return VerifyReport(len(todo), len(wanted) - len(todo), time.perf_counter() - t0, counts,
                        grew, broken)


def select_cells(store: RunStore, meta: dict, cells: list[int] | None,
                 digest: str) -> tuple[dict[int, dict], list[int], list[int]]:
    """(stored models by cell, the cells asked for, those without fields of pass ``digest``).

    A requested cell the run has not computed with its current options is an InputError.
    """
    models = {int(m["id"].split("_")[1]): m for m in store.cells(meta["options_hash"])}
    wanted = sorted(models) if cells is None else list(cells)
    missing = [k for k in wanted if k not in models]
    if missing:
        raise InputError(f"cell_{missing[0]} (and {len(missing) - 1} more) not computed "
                         "with the run's current options", file=store.path,
                         fix="run `reach run --out RUN --cells ...` for them first")
    return models, wanted, [k for k in wanted if models[k].get("verified_hash") != digest]


def _drain(results: Iterator, store: RunStore, digest: str, counts: dict,
           bar: Any) -> tuple[int, int]:
    """Store each cell's verified fields atomically; (how many U grew, how many were broken)."""
    grew = broken = 0
    for r in results:
        f = r.fields(digest)
        store.update_cell(r.k, **f, verified_method="checker")
        counts[r.status.value] += 1
        grew += int(r.grew)
        broken += int(f["verified_broken"])
        bar.update(1)
    return grew, broken


# -- the verified graph -----------------------------------------------------------------------
def verified_graph(n_cells: int, models: list[dict], digest: str | None = None) -> CellGraph:
    """Graph on verified successors only; unsafe unless ``verified`` and inside the grid."""
    succ: dict[int, list[int]] = {}
    unsafe = set(range(n_cells))
    for m in models:
        if m.get("verified_status") is None or (digest and m.get("verified_hash") != digest):
            continue
        k = int(m["id"].split("_")[1])
        succ[k] = [int(s.split("_")[1]) for s in m.get("verified_successors") or []]
        if m["verified_status"] == VerifiedStatus.VERIFIED.value and \
                not m.get("verified_leaves_grid", True):
            unsafe.discard(k)
    return CellGraph(n_cells, succ, frozenset(unsafe))


def verified_summary(run_dir: str, graph_options: GraphOptions | None = None) -> dict | None:
    """P1/P2 on the verified graph, or None when no cell of the run has verified fields."""
    from reach.pipeline import build_system

    graph_options = graph_options or GraphOptions()
    with RunStore.open(run_dir) as store:
        meta = store.meta()
        models = [m for m in store.cells(meta.get("options_hash"))
                  if m.get("verified_status") is not None]
    if not models or "system" not in meta:
        return None
    system = build_system(meta["system"], tuple(meta["grid"]))
    grid = system.grid
    graph = verified_graph(grid.n_cells, models)
    p1 = safe_region(graph)
    p2 = forward_reach(graph, initial_cells(grid, graph_options), graph_options)
    by = {s.value: sum(m["verified_status"] == s.value for m in models) for s in VerifiedStatus}
    broken = sum(bool(m.get("verified_broken")) for m in models)
    grew = sum(bool(m.get("verified_grew")) for m in models)
    return {"cells_with_verified_fields": len(models), "status_counts": by,
            "sampled_U_broken": broken, "U_grew": grew,
            "p1": {"safe_cells": p1.safe, "safe_percent": p1.percent,
                   "paper_safe_percent": system.paper_p1_verified_percent,
                   "complete": len(models) == grid.n_cells},
            "p2": {"converged": p2.converged, "converged_step": p2.converged_step,
                   "reaches_unsafe": p2.reaches_unsafe,
                   "first_unsafe_step": p2.first_unsafe_step,
                   "cells_per_step": p2.cells_per_step}}


def format_verified(v: dict) -> list[str]:
    """Human lines of :func:`verified_summary` for ``reach summary``."""
    p1, p2, c = v["p1"], v["p2"], v["status_counts"]
    note = "" if p1["complete"] else "  (cells without verified fields count as unsafe)"
    return [f"verified U: {v['cells_with_verified_fields']} cells with verified fields "
            f"({c['verified']} verified, {c['verified_unresolved']} verified but leave gamma, "
            f"{c['undecided']} undecided, {c['not_checked']} already unsafe; "
            f"{v['sampled_U_broken']} sampled U broken by a counterexample, {v['U_grew']} U grew)",
            f"P1 (verified U): {p1['safe_cells']} safe cells = {p1['safe_percent']:.2f} %"
            + ("" if p1["paper_safe_percent"] is None else
               f" (paper: {p1['paper_safe_percent']:.0f} %)") + note,
            "P2 (verified U): " + (f"converged at step {p2['converged_step']}" if p2["converged"]
                                   else "not converged") +
            (f"; reaches an unsafe cell at step {p2['first_unsafe_step']}"
             if p2["reaches_unsafe"] else "; never reaches an unsafe cell")]


# -- CLI --------------------------------------------------------------------------------------
_EPILOG = """\
examples:
  reach verify runs/paper --cells 8000-8063 --timeout 60 --workers 2
  reach verify runs/paper              # resume: cells verified with these options are skipped
  reach summary runs/paper             # adds P1/P2 on the verified graph
  reach verify runs/paper --u-from-bounds runs/sound/hz1 --workers 2   # no verifier queries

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
    v.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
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
                   "gamma touches, no verifier call (see reach/algorithms/bounded_u.py); give "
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
    if args.u_from_bounds:
        return _cmd_verify_from_bounds(args)
    if getattr(args, "checker_fallback", False):
        raise InputError("--checker-fallback needs --u-from-bounds", where="--checker-fallback",
                         fix="add --u-from-bounds BOUNDS_RUN, or drop the flag")
    vo, po = _checker_options(args)
    rep = verify_run(args.run, _cells_arg(args), vo, po, args.workers,
                     progress=not args.no_progress)
    _print_report(args, rep)
    return 0


def _checker_options(args: argparse.Namespace) -> tuple[VerifyOptions, VerifyPassOptions]:
    """The checker pass's options from the command line."""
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
    from reach.pipeline import build_system
    from reach.systems.grid import parse_cell_spec

    if args.cells == "all":
        return None
    with RunStore.open(args.run) as store:
        meta = store.meta()
    grid = build_system(meta.get("system", "taxinet"), tuple(meta.get("grid", (128, 128))))
    return parse_cell_spec(args.cells, grid.grid)


def _cmd_verify_from_bounds(args: argparse.Namespace) -> int:
    """``reach verify RUN --u-from-bounds BOUNDS_RUN``."""
    from reach.algorithms.bounded_u import BoundedUOptions
    from reach.verify_from_bounds import verify_run_from_bounds

    po = BoundedUOptions(gamma_retries=args.gamma_retries, skip_unsafe=not args.check_unsafe)
    cells = _cells_arg(args)
    keep: frozenset[str] = frozenset()
    if args.checker_fallback:              # a rerun must not overwrite the checker's results
        vo, pc = _checker_options(args)
        with RunStore.open(args.run) as store:
            keep = frozenset({pass_hash(store.meta(), vo, pc)})
    rep = verify_run_from_bounds(args.run, args.u_from_bounds, cells, po, args.workers,
                                 progress=not args.no_progress, keep_hashes=keep)
    if not args.checker_fallback:
        _print_report(args, rep)
        return 0
    _print_report(args, rep, _checker_fallback(args, cells, vo, pc, keep))
    return 0


def _checker_fallback(args: argparse.Namespace, cells: list[int] | None, vo: VerifyOptions,
                      pc: VerifyPassOptions, keep: frozenset[str]) -> VerifyReport:
    """The checker pass on the cells the cell bounds left unresolved or undecided (and on
    those it already did, ``keep``, which it then skips as done)."""
    with RunStore.open(args.run) as store:
        meta = store.meta()
        models = {int(m["id"].split("_")[1]): m for m in store.cells(meta["options_hash"])}
    wanted = sorted(models) if cells is None else cells
    left = {k for k in wanted if models[k].get("verified_method") == "cell-bounds"
            and models[k].get("verified_status") in (VerifiedStatus.VERIFIED_UNRESOLVED.value,
                                                     VerifiedStatus.UNDECIDED.value)}
    left |= {k for k in wanted if models[k].get("verified_hash") in keep}
    return verify_run(args.run, sorted(left), vo, pc, args.workers,
                      progress=not args.no_progress)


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
