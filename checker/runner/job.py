"""A job: what every chunk of one run shares, and the worker-side entry that runs a chunk.

A :class:`Job` is picklable and self-contained, so it can travel to a process of this machine
or to a Dask worker on another one: ``spec`` holds the inputs (system name, grid, options, the
network file's bytes as a :class:`NetworkFile`), ``setup(spec, threads)`` turns them into the
heavy per-process context once (loaded network, evaluator, bounder), and
``work(context, chunk)`` is a pure function of that context and a chunk of items (grid cells
of a reach run, rows of an instances.csv) returning one record per item (``reach`` returns a
:class:`reach.base.cells.CellRecord`, ``checker batch`` a result dict). A record must not depend on
which process ran it, next to which items, or in what order: reach draws each cell's random
stream from (seed, cell id) for that.

:func:`run_chunk` is what executors call: it builds the context on first use in a process and
keeps it for the next chunks of the same job (keyed by the job's token, the sha256 of its
pickled spec; one job's context is kept at a time, so a long-lived Dask worker does not pile up
networks of finished runs).
"""
from __future__ import annotations

import hashlib
import os
import pickle
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Job", "NetworkFile", "run_chunk"]


@dataclass(frozen=True)
class NetworkFile:
    """A network file that moves with the job: its bytes, sha256 and where it came from.

    :meth:`local_path` is the original path where that file is present and unchanged (the
    client's machine), else a copy in the temp folder, written once per machine and sha256."""

    path: str
    data: bytes = field(repr=False)
    sha256: str

    @classmethod
    def read(cls, path: str) -> "NetworkFile":
        """The file at ``path`` (its bytes and digest)."""
        with open(path, "rb") as fh:
            data = fh.read()
        return cls(os.path.abspath(path), data, hashlib.sha256(data).hexdigest())

    def local_path(self) -> str:
        """A path on this machine holding exactly these bytes."""
        try:
            with open(self.path, "rb") as fh:
                if hashlib.sha256(fh.read()).hexdigest() == self.sha256:
                    return self.path
        except OSError:
            pass
        suffix = ".onnx.gz" if self.path.endswith(".gz") else ".onnx"
        target = os.path.join(tempfile.gettempdir(), f"nncs-network-{self.sha256}{suffix}")
        if not os.path.exists(target):
            fd, tmp = tempfile.mkstemp(dir=os.path.dirname(target), suffix=".part")
            with os.fdopen(fd, "wb") as fh:
                fh.write(self.data)
            os.replace(tmp, target)
        return target


@dataclass(frozen=True)
class Job:
    """What the chunks of one run share (see module docstring). ``setup`` and ``work`` must be
    module-level functions (they are pickled by reference)."""

    name: str
    spec: Any
    setup: Callable[[Any, int], Any]
    work: Callable[[Any, Sequence[Any]], list[Any]]
    token: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        if not self.token:
            digest = hashlib.sha256(pickle.dumps((self.name, self.spec))).hexdigest()[:16]
            object.__setattr__(self, "token", digest)


_CONTEXT: dict[str, Any] = {}    # per process: {job token: context}, at most one entry


def run_chunk(job: Job, chunk: Sequence[Any], threads: int = 1) -> list[Any]:
    """Run one chunk of ``job`` in this process (context built on first use, then reused)."""
    if job.token not in _CONTEXT:
        _CONTEXT.clear()
        _CONTEXT[job.token] = job.setup(job.spec, threads)
    return job.work(_CONTEXT[job.token], chunk)
