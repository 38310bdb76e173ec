"""`reach verify RUN --u-from-bounds BOUNDS_RUN`: verified U from stored sound control bounds.

A driver of :mod:`reach.engine.proofs.bounded_u` (it touches the store, STYLE §1).
BOUNDS_RUN is a ``reach run --hz F --control-bounds sound`` run of the same network and grid;
its per-cell bounds [φ_lo, φ_hi] give each cell of RUN a sound U over its γ without a verifier
query. Results go into the same fields as the checker pass (``verified_U``, ``verified_status``,
``verified_successors``, ...), plus ``verified_method = "cell-bounds"``, so ``reach summary``,
``reach table`` and the report read them unchanged. Resumable: a cell whose ``verified_hash``
equals this pass's hash is skipped; the cells run on the run layer (:mod:`reach.runner`) in
chunks of 16, each finished chunk stored in one transaction.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from reach.engine.proofs.bounded_u import BoundedUOptions
from reach.engine.proofs.bounded_u_step import verify_cells_from_bounds
from reach.engine.reach_step.reachability import ReachOptions
from reach.graph.time_property import step_time_boxes
from reach.base.cells import CellRecord
from checker.errors import InputError
from reach.base.options import pass_hash_of
from reach.systems.registry import build_system
from reach.passes.scaffold import CellSpec, Worker, cell_job
from reach.runner import RunLock, check_workers, chunked, run_job
from reach.store.run_store import RunStore
from reach.passes.scaffold import VerifiedTally, VerifyReport, select_cells
from reach.store.bounds import merge_sound_bounds, merge_sound_bounds_and_lines

__all__ = ["METHOD", "bounds_pass_hash", "pass_hash_for", "verify_run_from_bounds"]

METHOD = "cell-bounds"
_CHUNK = 64     # cells per task, reached together: a task takes a few seconds


def bounds_pass_hash(meta: dict, bounds_hash: str, options: BoundedUOptions) -> str:
    """Hash of everything this pass's fields depend on."""
    return pass_hash_of([METHOD, meta.get("options_hash"), meta.get("network_sha256"),
                         bounds_hash, options.to_dict()])


def pass_hash_for(meta: dict, bounds_runs: list[str], options: BoundedUOptions) -> str:
    """The hash this pass stores in a cell's fields for the run with metadata ``meta``, proven
    from ``bounds_runs`` with ``options`` (what ``reach certify`` keeps and names its proofs by)."""
    return bounds_pass_hash(meta, merge_sound_bounds(bounds_runs, meta)[1], options)


@dataclass(frozen=True)
class _Inputs:
    """The cell-bounds pass's own inputs (travel with the job; no network: the bounds stand
    for it)."""

    bounds: dict
    lines: dict                 # cell -> sound (lower, upper) lines in the state; may be empty
    options: BoundedUOptions
    reach_options: ReachOptions
    digest: str


def _work(worker: Worker, items: Sequence[tuple[int, dict]]) -> list[CellRecord]:
    """Cells (k, stored model): the verified fields of each from the sound cell bounds (and,
    for a system with a time-window property, the re-reached step's sets per sub-interval)."""
    system, spec = worker.system, worker.inputs
    out = []
    for r in verify_cells_from_bounds(system, list(items), spec.bounds, spec.reach_options,
                                      spec.options, lines=spec.lines or None):
        r.time_boxes = step_time_boxes(system.time_property, r.reach, system.step_s)
        out.append(CellRecord(r.k, {**r.fields(spec.digest), "verified_method": METHOD}))
    return out


def verify_run_from_bounds(run_dir: str, bounds_run: str | list[str], cells: list[int] | None,
                           options: BoundedUOptions | None = None, workers: int | None = 1,
                           progress: bool = True, keep_hashes: frozenset[str] = frozenset(),
                           scheduler: str | None = None) -> VerifyReport:
    """Give (or resume giving) the requested cells of a run a U from sound cell bounds
    (several bounds runs: their per-cell intersection, :func:`merge_sound_bounds`).

    Cells whose verified fields carry a hash in ``keep_hashes`` (another pass's, e.g. the
    checker fallback's) are left as they are and counted as done."""
    options = options or BoundedUOptions()
    check_workers(workers)
    with RunStore.open(run_dir) as store, RunLock(run_dir):
        tally = VerifiedTally(store)
        meta = store.meta()
        if "options_hash" not in meta or meta.get("method") == "fixed-frequency":
            raise InputError("not an ∞ Hz run (or no metadata yet)", file=store.path,
                             fix="give a run made by `reach run` without --hz")
        system = build_system(meta["system"], tuple(meta["grid"]))
        bounds, lines, bounds_hash = merge_sound_bounds_and_lines(
            [bounds_run] if isinstance(bounds_run, str) else list(bounds_run), meta, system)
        digest = bounds_pass_hash(meta, bounds_hash, options)
        models, wanted, todo = select_cells(store, meta, cells, digest)
        todo = [k for k in todo if models[k].get("verified_hash") not in keep_hashes]
        if todo:
            spec = CellSpec(system, _Inputs(bounds, lines, options,
                                            ReachOptions(**meta.get("reach_options", {})), digest))
            run_job(cell_job("verify-cell-bounds", spec, _work),
                    chunked([(k, models[k]) for k in todo], _CHUNK),
                    tally.write,
                    workers=workers, scheduler=scheduler, desc="verify (cell bounds)",
                    progress=progress)
    return tally.report(len(todo), len(wanted))
