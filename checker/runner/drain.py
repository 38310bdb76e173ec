"""The client's loop: run a job's chunks on an executor, hand each finished chunk on, one bar.

:func:`drain` is the only place a fanned-out command waits for results. It passes every
finished chunk to ``write`` (for reach: one store transaction per chunk; for ``checker batch``:
the chunk's lines and one appended block of the results file), in whatever order chunks finish,
so a worker never writes anything itself and the client is the single writer. It advances one
progress bar, and on any exit, Ctrl-C included, stops the executor's work at once; what was
written stays, and a rerun resumes from it.

:func:`run_job` is the whole fan-out of one command: the executor of ``--workers`` /
``--scheduler`` made, drained, and closed on every path. An executor passed in is the caller's
(kept open, so that several jobs share its workers; the caller closes it).
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from checker.runner.executors import Executor, make_executor
from checker.runner.job import Job

__all__ = ["DrainReport", "drain", "chunked", "run_job"]


@dataclass(frozen=True)
class DrainReport:
    """What one :func:`drain` did: items (cells, instances) and chunks written, seconds of wall
    time, and how many workers the executor had (0: not recorded)."""

    cells: int
    chunks: int
    seconds: float
    workers: int = 0


def chunked(items: Sequence[Any], size: int) -> list[list[Any]]:
    """``items`` in consecutive chunks of ``size`` (the last may be shorter)."""
    return [list(items[s:s + size]) for s in range(0, len(items), size)]


def drain(executor: Executor, job: Job, chunks: Sequence[Sequence[Any]],
          write: Callable[[list[Any]], None], *, desc: str = "reach",
          progress: bool = True, unit: str = "cell") -> DrainReport:
    """Run ``chunks`` of ``job`` on ``executor``; ``write`` each finished chunk's records.

    The bar goes to stderr; ``write`` may print lines through ``tqdm.write`` so they stay above
    it."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    bar = tqdm(total=sum(len(c) for c in chunks), unit=unit, desc=desc, disable=not progress,
               smoothing=0.05)
    cells = n_chunks = 0
    results = executor.run(job, chunks)
    try:
        for records in results:
            write(records)
            cells += len(records)
            n_chunks += 1
            bar.update(len(records))
    finally:
        results.close()          # interrupted: cancel the rest now, not at interpreter exit
        bar.close()
    return DrainReport(cells, n_chunks, time.perf_counter() - t0, executor.workers)


def run_job(job: Job, chunks: Sequence[Sequence[Any]], write: Callable[[list[Any]], None], *,
            workers: int | None = None, scheduler: str | None = None,
            executor: Executor | None = None, desc: str = "reach", progress: bool = True,
            unit: str = "cell") -> DrainReport:
    """:func:`drain` on ``executor``; without one, on the executor of ``workers`` /
    ``scheduler`` (:func:`~checker.runner.executors.make_executor`), made here and closed on
    every exit. A given executor stays open (its owner closes it)."""
    if executor is not None:
        return drain(executor, job, chunks, write, desc=desc, progress=progress, unit=unit)
    with make_executor(workers, scheduler) as own:
        return drain(own, job, chunks, write, desc=desc, progress=progress, unit=unit)
