"""`reach verify RUN`: the "∞ with verified U" pass over a stored run.

A driver (it touches the store; the per-cell work is
``reach.engine.proofs.verified_step.verify_cell``). For each requested cell it reads the stored
model, verifies/re-bloats U with ``checker`` and writes the verified fields
(``verified_U``, ``verified_status``, ``verified_successors``, ``verified_leaves_grid``, ...)
into that cell's model JSON (one transaction per finished cell, from this process only). The
cells run on the run layer (:mod:`reach.runner`), one cell per task: a local pool or a Dask
cluster. Resumable: a cell whose ``verified_hash`` equals this pass's hash (run options hash +
verifier options + pass options) is skipped. The verified graph and summary are in
:mod:`reach.results.summary`.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from checker.batch import checker_executor
from checker.options import VerifyOptions
from reach.engine.reach_step.reachability import ReachOptions
from reach.graph.time_property import step_time_boxes
from reach.engine.proofs.verified_step import VerifiedStatus, VerifyPassOptions, verify_cell
from reach.base.cells import CellRecord, cell_name, models_by_cell
from checker.errors import InputError
from reach.base.options import pass_hash_of
from reach.systems.inputs import build_system, load_controller
from reach.runner import Job, NetworkFile, RunLock, check_workers, run_job
from reach.store.run_store import RunStore
from reach.results.summary import format_verified, verified_graph, verified_summary

__all__ = ["VerifyReport", "pass_hash", "run_checker_cells", "select_cells", "verify_run",
           "verified_graph",
           "verified_summary", "format_verified", "VerifiedTally"]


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
    return pass_hash_of([meta.get("options_hash"), meta.get("network_sha256"), vo,
                         options.to_dict()])


@dataclass(frozen=True)
class _Spec:
    """What a worker needs to verify cells of a run (travels with the job)."""

    system: str
    grid_shape: tuple[int, ...]
    network: NetworkFile
    verify_options: VerifyOptions
    options: VerifyPassOptions
    reach_options: ReachOptions
    digest: str


def _setup(spec: _Spec, threads: int) -> tuple:
    """Per worker process: system, network (the checker keeps to one thread: shared machine)."""
    system = build_system(spec.system, spec.grid_shape)
    return system, load_controller(spec.network.local_path(), system), spec


def _work(context: tuple, items: Sequence[tuple[int, dict]]) -> list[CellRecord]:
    """Cells (k, stored model): the verified fields of each (and, for a system with a
    time-window property, the sets of a new reach step per sub-interval)."""
    system, network, spec = context
    out = []
    for k, model in items:
        r = verify_cell(system, network, k, model, spec.verify_options, spec.reach_options,
                        spec.options)
        r.time_boxes = step_time_boxes(system.time_property, r.reach, system.step_s)
        out.append(CellRecord(r.k, {**r.fields(spec.digest), "verified_method": "checker"}))
    return out


class VerifiedTally:
    """The single writer of a verify pass's fields (one transaction per finished chunk), and
    the counts of what came back; both passes (checker, cell bounds) report through it."""

    def __init__(self, store: RunStore) -> None:
        self.store = store
        self.counts: dict[str, int] = {s.value: 0 for s in VerifiedStatus}
        self.grew = self.broken = 0
        self.t0 = time.perf_counter()

    def write(self, records: list[CellRecord]) -> None:
        """Store a finished chunk's verified fields; count them."""
        self.store.update_records(records)
        for r in records:
            self.counts[r.model["verified_status"]] += 1
            self.grew += int(bool(r.model.get("verified_grew")))
            self.broken += int(bool(r.model.get("verified_broken")))

    def report(self, computed: int, wanted: int) -> VerifyReport:
        """The pass's report: ``computed`` of ``wanted`` cells done here, the rest kept."""
        return VerifyReport(computed, wanted - computed, time.perf_counter() - self.t0,
                            self.counts, self.grew, self.broken)


def verify_run(run_dir: str, cells: list[int] | None, verify_options: VerifyOptions,
               options: VerifyPassOptions | None = None, workers: int | None = 1,
               progress: bool = True, scheduler: str | None = None) -> VerifyReport:
    """Verify (or resume verifying) U of the requested stored cells of a run."""
    options = options or VerifyPassOptions()
    check_workers(workers)
    with RunStore.open(run_dir) as store, RunLock(run_dir):
        tally = VerifiedTally(store)
        meta = store.meta()
        if "options_hash" not in meta:
            raise InputError("the run has no metadata yet", file=store.path,
                             fix="run `reach run --out RUN` first")
        digest = pass_hash(meta, verify_options, options)
        models, wanted, todo = select_cells(store, meta, cells, digest)
        run_checker_cells(meta, [(k, models[k]) for k in todo], verify_options, options,
                          tally.write, workers, progress, scheduler)
    return tally.report(len(todo), len(wanted))


def run_checker_cells(meta: dict, items: list[tuple[int, dict]], verify_options: VerifyOptions,
                      options: VerifyPassOptions, write: Callable[[list[CellRecord]], None],
                      workers: int | None = 1, progress: bool = True,
                      scheduler: str | None = None) -> None:
    """The checker's re-bloat of the stored models ``items`` (cell, model) of the run with
    metadata ``meta``; each finished cell's record (this pass's fields, ``verified_hash`` =
    :func:`pass_hash`) is handed to ``write``, the caller's single writer (it holds the run's
    lock). :func:`verify_run` stores them as they are; ``reach certify``'s tightening stage
    keeps them beside the cell's other proof and picks one."""
    if not items:
        return
    digest = pass_hash(meta, verify_options, options)
    spec = _Spec(meta["system"], tuple(meta["grid"]), NetworkFile.read(meta["network"]),
                 verify_options, options, ReachOptions(**meta.get("reach_options", {})), digest)
    # one cell per task: a cell takes seconds to minutes of verifier time
    with checker_executor(workers, scheduler) as executor:
        run_job(Job("verify", spec, _setup, _work), [[item] for item in items], write,
                executor=executor, desc="verify", progress=progress)


def select_cells(store: RunStore, meta: dict, cells: list[int] | None,
                 digest: str) -> tuple[dict[int, dict], list[int], list[int]]:
    """(stored models by cell, the cells asked for, those without fields of pass ``digest``).

    A requested cell the run has not computed with its current options is an InputError.
    """
    models = models_by_cell(store.cells(meta["options_hash"]))
    wanted = sorted(models) if cells is None else list(cells)
    missing = [k for k in wanted if k not in models]
    if missing:
        raise InputError(f"{cell_name(missing[0])} (and {len(missing) - 1} more) not computed "
                         "with the run's current options", file=store.path,
                         fix="run `reach run --out RUN --cells ...` for them first")
    return models, wanted, [k for k in wanted if models[k].get("verified_hash") != digest]
