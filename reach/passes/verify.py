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

from checker.options import VerifyOptions
from reach.engine.proofs.verified_step import VerifyPassOptions
from checker.errors import InputError
from reach.runner import RunLock, check_workers
from reach.store.run_store import RunStore
from reach.passes.checker_cells import pass_hash, run_checker_cells
from reach.passes.scaffold import VerifiedTally, VerifyReport, select_cells

__all__ = ["verify_run"]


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
