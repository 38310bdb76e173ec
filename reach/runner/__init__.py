"""The run layer: every command that fans cells out runs through here.

API (what a driver, or a new command such as a certification pass, writes)::

    from reach.runner import Job, NetworkFile, drain, chunked, make_executor, RunLock

    job = Job("reach", spec, setup=_setup, work=_work)   # spec: picklable inputs
    with RunStore.open(run_dir, create=True) as store, RunLock(run_dir):
        todo = [k for k in cells if k not in store.done_cells(digest)]
        executor = make_executor(workers, scheduler)     # local pool or Dask
        try:
            drain(executor, job, chunked(todo, 32),
                  lambda recs: store.put_records(recs, digest), desc="reach")
        finally:
            executor.close()

* **Task** = one chunk of cells and a pure function of (system, options, cells) -> records:
  ``work(context, chunk) -> list[CellRecord]``, where ``context = setup(spec, threads)`` is built
  once per worker process from the job's picklable ``spec`` (:mod:`reach.runner.job`). Records
  depend on nothing else: each cell's random stream is (seed, cell id), so the executor, the
  worker count, the chunking and the order never change a result.
* **Executor** (:mod:`reach.runner.executors`): :class:`LocalPoolExecutor` (``--workers N``,
  default all cores) or :class:`DaskExecutor` (``--scheduler tcp://HOST:8786`` or ``local:N``).
  It yields each chunk's records as that chunk finishes; lost workers cost only the chunks
  they had not returned, which run again.
* **Drain** (:mod:`reach.runner.drain`): the client is the one writer of the SQLite store, one
  transaction per finished chunk; one progress bar; one Ctrl-C path (the executor is stopped,
  stored chunks stay, a rerun resumes).
* **Lock** (:mod:`reach.runner.lock`): one run per folder at a time.

The run layer never opens the store itself and never parses flags: drivers own the store and
the options hash, front ends own argparse.
"""
from __future__ import annotations

from reach.cells import CellRecord
from reach.runner.drain import DrainReport, chunked, drain
from reach.runner.executors import DaskExecutor, Executor, LocalPoolExecutor, make_executor
from reach.runner.job import Job, NetworkFile, run_chunk
from reach.runner.lock import RunLock

__all__ = ["CellRecord", "DaskExecutor", "DrainReport", "Executor", "Job", "LocalPoolExecutor",
           "NetworkFile", "RunLock", "chunked", "drain", "make_executor", "run_chunk"]
