"""The generic run layer: fan a job's chunks out to a local pool or a Dask cluster, drain them.

Why here: ``checker`` is the lowest layer of the project (it imports nothing from ``reach`` or
``vnngen``), and both ``checker batch`` and every fanning-out command of ``reach`` run on this
one layer. Nothing in it knows a grid, a store or a network format: ``reach.runner`` adds the
run-folder lock and the cell records, and the drivers own the SQLite store and the options hash.
Stdlib only at import time (``distributed``, ``tqdm`` load when used).

API::

    from checker.runner import Job, chunked, run_job

    job = Job("batch", spec, setup=_setup, work=_work)     # spec: picklable inputs
    run_job(job, chunked(todo, 8), write, workers=2)       # or scheduler="local:2"

* **Task** = one chunk of items and a pure function of (context, chunk) -> records:
  ``work(context, chunk)``, where ``context = setup(spec, threads)`` is built once per worker
  process from the job's picklable ``spec`` (:mod:`checker.runner.job`). Records depend on
  nothing else, so the executor, the worker count, the chunking and the order never change a
  result.
* **Executor** (:mod:`checker.runner.executors`): :class:`LocalPoolExecutor` (``--workers N``)
  or :class:`DaskExecutor` (``--scheduler tcp://HOST:8786`` or ``local:N``). It yields each
  chunk's records as that chunk finishes; lost workers cost only the chunks they had not
  returned, which run again.
* **Drain** (:mod:`checker.runner.drain`): the client is the one writer (one ``write`` call per
  finished chunk), one progress bar, one Ctrl-C path (the executor is stopped, written chunks
  stay, a rerun resumes).
"""
from __future__ import annotations

from checker.runner.drain import DrainReport, chunked, drain, run_job
from checker.runner.executors import (DaskExecutor, Executor, LocalPoolExecutor, check_scheduler,
                                      check_workers, make_executor)
from checker.runner.job import Job, NetworkFile, run_chunk

__all__ = ["DaskExecutor", "DrainReport", "Executor", "Job", "LocalPoolExecutor", "NetworkFile",
           "check_scheduler", "check_workers", "chunked", "drain", "make_executor", "run_chunk",
           "run_job"]
