"""Executors: where the chunks of a job run. A local process pool, or a Dask cluster.

Both satisfy :class:`Executor`: ``run(job, chunks)`` yields each chunk's records as that chunk
finishes (any order), ``close()`` ends the workers it started, ``workers`` is how many there are.
Neither touches the store; the caller (:func:`checker.runner.drain.drain`) is the one writer.
An executor may run several jobs one after the other (``reach run --cells reachable`` runs one
job per frontier round); its workers stay up until ``close()`` (also a context manager).

* :class:`LocalPoolExecutor` (default, ``--workers N``): ``N`` spawned processes of this machine,
  each loading the job's context once (``initializer``), torch threads = cores // N. Non-daemonic
  (``concurrent.futures.ProcessPoolExecutor``), because the checker forks MILP children.
  Workers end with the client (:func:`checker.runner.worker_exit.exit_with_parent`). A worker
  that dies (killed, out of memory) breaks the pool: the chunks not yet returned run again on a
  fresh pool; after :data:`MAX_POOL_RESTARTS` breaks the run stops (what is stored stays; a
  rerun resumes).
  ``N == 1`` runs the chunks in this process, without a pool. The pool outlives a ``run()``:
  the next run of a job with the same token (same spec) reuses its workers and their loaded
  context (starting a spawned worker costs its imports and kernel compiles, seconds each); a
  job with another token gets a fresh pool.
* :class:`DaskExecutor` (``--scheduler tcp://HOST:8786`` or ``--scheduler local:N``): the job is
  scattered to every worker once, one task per chunk. Dask reschedules the tasks of a lost worker
  elsewhere (a task that kills ``distributed.scheduler.allowed-failures`` workers fails the run).
  ``local:N`` starts a ``LocalCluster`` of N single-threaded, non-daemonic worker processes that
  end with this process and see this process's environment (BLAS threads included).

Results do not depend on the executor, the worker count or the order, with one caveat the
environment owns: the sound control bounds (``--hz F``) come out of float64 BLAS products whose
last bits depend on the BLAS thread count (both results are sound). Remote Dask workers run one
BLAS thread (Dask's default); a local run with ``OPENBLAS_NUM_THREADS=1`` (as ``make bench``
sets) stores the same bits.

:func:`make_executor` picks one from the command-line values.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from checker.errors import InputError, SolverError
from checker.runner.job import Job, run_chunk
from checker.runner.worker_exit import exit_with_parent

__all__ = ["Executor", "LocalPoolExecutor", "DaskExecutor", "check_scheduler", "check_workers",
           "make_executor", "MAX_POOL_RESTARTS"]

MAX_POOL_RESTARTS = 3


class Executor(Protocol):
    """Runs the chunks of a job somewhere; yields each chunk's records as it finishes."""

    workers: int
    description: str

    def run(self, job: Job, chunks: Sequence[Sequence[Any]]) -> Iterator[list[Any]]:
        """Each chunk's records, in the order chunks finish."""
        ...

    def close(self) -> None:
        """End the workers this executor started."""
        ...


class _ClosingContext:
    """``with executor: ...`` closes it on every exit."""

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# -- local process pool -----------------------------------------------------------------------
_POOL_JOB: dict[str, Any] = {}   # per pool worker: the job and its torch thread count


def _pool_init(job: Job, threads: int) -> None:
    """Pool worker start: end with the client; remember the job (sent once, not per chunk).
    Ctrl-C reaches the whole process group: the client alone handles it (it stops the pool),
    so a worker and the solver children it forks ignore it instead of each printing a
    KeyboardInterrupt traceback."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_with_parent()
    _POOL_JOB.update(job=job, threads=threads)


def _pool_chunk(chunk: Sequence[Any]) -> list[Any]:
    return run_chunk(_POOL_JOB["job"], chunk, _POOL_JOB["threads"])


class LocalPoolExecutor(_ClosingContext):
    """``workers`` processes of this machine (1: this process); see module docstring."""

    def __init__(self, workers: int | None = None) -> None:
        workers = os.cpu_count() or 1 if workers is None else workers
        check_workers(workers)
        self.workers = workers
        self.threads = max(1, (os.cpu_count() or 1) // workers)
        self.description = f"local pool of {workers} process{'es' if workers > 1 else ''}"
        self._pool: ProcessPoolExecutor | None = None
        self._pool_token = ""          # the token of the job the pool's workers were given

    def run(self, job: Job, chunks: Sequence[Sequence[Any]]) -> Iterator[list[Any]]:
        """Each chunk's records as it finishes (see the class docstring)."""
        if self.workers == 1:
            for chunk in chunks:
                yield run_chunk(job, chunk, self.threads)
            return
        left = dict(enumerate(chunks))
        restarts = 0
        while left:
            pool = self._start(job)
            futures: dict[Future, int] = {pool.submit(_pool_chunk, c): i for i, c in left.items()}
            try:
                while futures:
                    done, _ = wait(futures, return_when=FIRST_COMPLETED)
                    for f in done:
                        i = futures.pop(f)
                        records = f.result()
                        del left[i]
                        yield records
            except BrokenProcessPool:
                restarts += 1
                self.close()
                if restarts > MAX_POOL_RESTARTS:
                    raise SolverError(f"worker processes died {restarts} times (out of memory? "
                                      "killed?); the finished chunks are stored, run again to "
                                      "resume") from None
            finally:
                if left and self._pool is not None:   # interrupted, or a chunk raised
                    self.close()

    def _start(self, job: Job) -> ProcessPoolExecutor:
        """The pool for ``job``: the running one when it was started for the same token."""
        if self._pool is not None and self._pool_token == job.token:
            return self._pool
        self.close()
        self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"),
                                         initializer=_pool_init, initargs=(job, self.threads))
        self._pool_token = job.token
        return self._pool

    def close(self) -> None:
        """Stop the pool now: queued chunks are cancelled, running ones are terminated (their
        cells were not stored and run again on resume)."""
        pool, self._pool, self._pool_token = self._pool, None, ""
        if pool is None:
            return
        procs = list(getattr(pool, "_processes", None) or {})   # no public handle on them
        processes = [pool._processes[p] for p in procs] if procs else []
        pool.shutdown(wait=False, cancel_futures=True)
        for p in processes:
            if p.is_alive():
                p.terminate()
        for p in processes:
            p.join(5)


# -- Dask ------------------------------------------------------------------------------------
# Dask's housekeeping, made rare. Its defaults suit interactive clusters: a statistical profiler
# that walks the task thread's stack every 10 ms, an event-loop tick every 20 ms, a memory monitor
# every 100 ms. On a run whose tasks are seconds-long chunks of CPU-bound cells and
# whose cores are all busy, that housekeeping competes with the cells for the cores and the GIL
# (measured in BENCHMARKS.md, section "run layer"). None of it changes a result: tasks are pure and
# run exactly as before. A remote cluster's workers keep their own configuration (start them with
# the same settings: docs/running.md).
QUIET_DASK_CONFIG: dict[str, Any] = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.worker.memory.monitor-interval": "1s",
}


class DaskExecutor(_ClosingContext):
    """One task per chunk on a Dask cluster: ``tcp://HOST:PORT`` or ``local:N``."""

    def __init__(self, scheduler: str) -> None:
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--scheduler needs the `distributed` package", where="--scheduler",
                             fix="pip install distributed (or run without --scheduler)") from None
        self._cluster = None
        if scheduler.startswith("local:"):
            n = _positive_int(scheduler[len("local:"):])
            # non-daemonic workers: the checker pass forks MILP solver children. BLAS threads
            # as this process's environment says, like the local pool's workers (Dask's
            # default pins one): the sound control bounds' float64 products differ in the last
            # bits with the BLAS thread count, and local:N must store what --workers N does
            dask.config.set({"distributed.worker.daemon": False,
                             "distributed.nanny.pre-spawn-environ": {
                                 "OMP_NUM_THREADS": None, "MKL_NUM_THREADS": None,
                                 "OPENBLAS_NUM_THREADS": None},
                             **QUIET_DASK_CONFIG})
            self._cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                         dashboard_address=":0", silence_logs=40)
            self._client = Client(self._cluster)
            self._client.run(exit_with_parent)      # workers end with this process
        else:
            try:
                self._client = Client(scheduler, timeout="20s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"cannot reach the Dask scheduler {scheduler} ({exc})",
                                 where="--scheduler", fix="start it with `dask scheduler` and "
                                 "give its address, e.g. tcp://HOST:8786") from None
        self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))
        self.description = f"Dask cluster at {self._client.scheduler.address} " \
                           f"({self.workers} workers at start)"

    @property
    def client(self) -> Any:
        """The ``distributed.Client`` (for tests and diagnostics)."""
        return self._client

    def run(self, job: Job, chunks: Sequence[Sequence[Any]]) -> Iterator[list[Any]]:
        """Each chunk's records as it finishes; the scheduler retries a lost worker's tasks."""
        from distributed import KilledWorker, as_completed

        job_future = self._client.scatter(job, broadcast=True, hash=False)
        futures = [self._client.submit(run_chunk, job_future, list(c), 1, pure=False)
                   for c in chunks]
        try:
            for f in as_completed(futures):
                try:
                    records = f.result()
                except KilledWorker as exc:
                    raise SolverError(f"a chunk killed {exc.args[0] if exc.args else 'its'} "
                                      "workers repeatedly (out of memory?); the finished chunks "
                                      "are stored, run again to resume") from None
                f.release()
                yield records
        finally:
            self._client.cancel(futures)
            job_future.release()

    def close(self) -> None:
        """Disconnect; a ``local:N`` cluster is shut down, a remote one keeps running."""
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise InputError(f"bad --scheduler local:{text}", where="--scheduler",
                         fix="give local:N with N >= 1 workers, e.g. local:2")
    return int(text)


def check_workers(workers: int | None) -> None:
    """The one-line error of ``--workers N`` with N < 1 (None = all cores is fine)."""
    if workers is not None and workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}", where="--workers",
                         fix="e.g. --workers 2")


def check_scheduler(scheduler: str | None) -> None:
    """InputError for a ``--scheduler`` that is not an address or ``local:N`` (checked before a
    run writes anything; reaching the address is the executor's job)."""
    if not scheduler:
        return
    if scheduler.startswith("local:"):
        _positive_int(scheduler[len("local:"):])
    elif not ("://" in scheduler or ":" in scheduler):
        raise InputError(f"bad --scheduler {scheduler[:40]!r}", where="--scheduler",
                         fix="give a scheduler address (tcp://HOST:8786) or local:N")


def make_executor(workers: int | None = None, scheduler: str | None = None) -> Executor:
    """The executor of ``--workers N`` (local pool; None = all cores) or ``--scheduler S``."""
    if not scheduler:
        return LocalPoolExecutor(workers)
    check_scheduler(scheduler)
    return DaskExecutor(scheduler)
