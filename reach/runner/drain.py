"""The client's loop: run a job's chunks on an executor, store each finished chunk, one bar.

:func:`drain` is the only place a fanned-out command waits for results. It writes every
finished chunk through ``write`` (one store transaction per chunk, in whatever order chunks
finish: the store is the single writer's, so a worker never opens it), advances one progress
bar, and on any exit, Ctrl-C included, stops the executor's work at once; what was written
stays, and a rerun resumes from the store.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from reach.cells import CellRecord
from reach.runner.executors import Executor
from reach.runner.job import Job

__all__ = ["DrainReport", "drain", "chunked"]


@dataclass(frozen=True)
class DrainReport:
    """What one :func:`drain` did: cells and chunks written, seconds of wall time."""

    cells: int
    chunks: int
    seconds: float


def chunked(items: Sequence[Any], size: int) -> list[list[Any]]:
    """``items`` in consecutive chunks of ``size`` (the last may be shorter)."""
    return [list(items[s:s + size]) for s in range(0, len(items), size)]


def drain(executor: Executor, job: Job, chunks: Sequence[Sequence[Any]],
          write: Callable[[list[CellRecord]], None], *, desc: str = "reach",
          progress: bool = True) -> DrainReport:
    """Run ``chunks`` of ``job`` on ``executor``; ``write`` each finished chunk's records."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    bar = tqdm(total=sum(len(c) for c in chunks), unit="cell", desc=desc, disable=not progress,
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
    return DrainReport(cells, n_chunks, time.perf_counter() - t0)
