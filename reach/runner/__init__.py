"""The run layer of ``reach``: every command that fans cells out runs through here.

The generic part (jobs, executors, the drain loop) is :mod:`checker.runner`, shared with
``checker batch`` (checker is the lowest layer and never imports reach); this package adds what
is reach's own: the cell records the drivers return and the one-run-per-folder lock.

API (what a driver, or a new command such as a certification pass, writes)::

    from reach.runner import Job, NetworkFile, chunked, run_job, RunLock

    job = Job("reach", spec, setup=_setup, work=_work)   # spec: picklable inputs
    with RunStore.open(run_dir, create=True) as store, RunLock(run_dir):
        todo = [k for k in cells if k not in store.done_cells(digest)]
        run_job(job, chunked(todo, 32), lambda recs: store.put_records(recs, digest),
                workers=workers, scheduler=scheduler, desc="reach")

* **Task** = one chunk of cells and a pure function of (system, options, cells) -> records:
  ``work(context, chunk) -> list[CellRecord]``, where ``context = setup(spec, threads)`` is built
  once per worker process from the job's picklable ``spec``. Records depend on nothing else:
  each cell's random stream is (seed, cell id), so the executor, the worker count, the chunking
  and the order never change a result.
* **Executor**: :class:`LocalPoolExecutor` (``--workers N``, default all cores) or
  :class:`DaskExecutor` (``--scheduler tcp://HOST:8786`` or ``local:N``).
* **Drain**: the client is the one writer of the SQLite store, one transaction per finished
  chunk; one progress bar; one Ctrl-C path (the executor is stopped, stored chunks stay, a
  rerun resumes).
* **Lock** (:mod:`reach.store.lock`): one run per folder at a time.

The run layer never opens the store itself and never parses flags: drivers own the store and
the options hash, front ends own argparse.
"""
from __future__ import annotations

from checker.runner import (DaskExecutor, DrainReport, Executor, Job, LocalPoolExecutor,
                            NetworkFile, check_scheduler, check_workers, chunked, drain,
                            make_executor, run_chunk, run_job)
from reach.base.cells import CellRecord
from reach.store.lock import RunLock

__all__ = ["CellRecord", "DaskExecutor", "DrainReport", "Executor", "Job", "LocalPoolExecutor",
           "NetworkFile", "RunLock", "check_scheduler", "check_workers", "chunked", "drain",
           "make_executor", "run_chunk", "run_job"]
