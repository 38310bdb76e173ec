"""``checker batch`` on the run layer: every row of an instances.csv, in a pool or on Dask.

A task is a chunk of rows (:class:`BatchItem`: the resolved files and the row's
:class:`~checker.options.VerifyOptions`) and :func:`_work` a pure function of it: each row is
read, checked and verified by :func:`checker.instance.run_instance` exactly as ``checker verify``
does, so a verdict depends on the files and the options only, never on the executor, the worker
count or the order the rows finish in (with one caveat the budget owns: a row that needs about
its whole ``timeout`` may time out on a busier worker). Every ``sat`` carries the counterexample
that onnxruntime confirmed on the original file inside the engine; nothing is decided here.

:func:`run_batch` is the client: it runs the rows on :func:`checker.runner.run_job` (local pool
of ``--workers N``, default 1 = this process as before, or ``--scheduler ADDRESS|local:N``), and
hands each finished chunk to the caller in csv order (rows that finish early wait for the rows
above them), so the printed lines are the same whatever ran them.

Resume (``--results FILE``): the client is the one writer of a JSON-lines results file, one
object per finished row with a key = sha256 of (the row's file names, both files' bytes, the
options). The file is rewritten whole through a temp file and ``os.replace`` after every
finished chunk, so a batch killed at any point (``kill -9`` included) leaves the rows finished
before it, never half a line; the next run with the same files and options takes those rows
from the file and runs only the others. A row whose files or options changed runs again.

The file is a store of finished work, not of one run: rows it holds that this batch does not
ask for (another csv, other options such as another ``--timeout``, files since edited) are
written back unchanged, never dropped, so a rerun of that other work still finds them. One
batch at a time writes a results file (:class:`checker.file_lock.FileLock` on
``FILE.lock``): a second batch on the same file is refused at once instead of computing every
row again beside the first.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass

from checker.errors import InputError, os_error_input
from checker.instance import Instance
from checker.io.digest import file_sha256
from checker.options import VerifyOptions

__all__ = ["BatchItem", "ResultsFile", "checker_executor", "row_key", "run_batch"]


@dataclass(frozen=True)
class BatchItem:
    """One row to decide: its 1-based place in the batch, csv line, files and options."""

    index: int
    line: int
    onnx: str
    vnnlib: str
    options: VerifyOptions


@dataclass(frozen=True)
class _Spec:
    """What every worker of a batch shares: how networks are loaded."""

    no_cache: bool


def _setup(spec: _Spec, threads: int) -> dict:
    """Per worker process: the network loader (converted-network cache unless --no-cache) and
    the networks loaded so far (a benchmark lists one network for many properties)."""
    if spec.no_cache:
        from checker.io.onnx_graph import load_network as load
    else:
        from checker.io.network_cache import load_network_cached as load
    return {"load": load, "nets": {}}


def _work(context: dict, chunk: Sequence[BatchItem]) -> list[dict]:
    """Decide each row of ``chunk``; bad input of a row is its result ('error'), not a crash."""
    from checker.instance import run_instance

    nets = context["nets"]

    def load(path: str):
        if path not in nets:
            nets[path] = context["load"](path)
        return nets[path]

    out = []
    for item in chunk:
        t0 = time.perf_counter()
        try:
            o = run_instance(item.onnx, item.vnnlib, item.options, load=load)
            rec = {"result": o.result, "counterexample": o.as_json()["counterexample"],
                   "error": None}
        except InputError as exc:
            rec = {"result": "error", "counterexample": None, "error": exc.one_line()}
        out.append({"index": item.index, **rec, "seconds": round(time.perf_counter() - t0, 4)})
    return out


def checker_executor(workers: int | None, scheduler: str | None):
    """The executor of a checker fan-out (``checker batch``, ``reach verify``). Worker processes
    get one BLAS thread each (set before they start, they inherit it): the verifier's many small
    products run slower with more, and several workers share the cores anyway."""
    from checker.runner import make_executor

    ex = make_executor(workers, scheduler)
    if ex.workers > 1 or scheduler:
        os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
        os.environ.setdefault("OMP_NUM_THREADS", "1")
    return ex


def row_key(names: tuple[str, str], inst: Instance, options: VerifyOptions,
            digests: dict[str, str]) -> str:
    """What a stored row depends on: names, both files' bytes, the options (sha256, 16 hex)."""
    import hashlib

    for path in (inst.onnx, inst.vnnlib):
        if path not in digests:
            digests[path] = file_sha256(path)
    blob = json.dumps([list(names), digests[inst.onnx], digests[inst.vnnlib], asdict(options)],
                      sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


class ResultsFile:
    """The JSON-lines results file of a batch (see the module docstring); single writer."""

    def __init__(self, path: str) -> None:
        self.path = path
        self._rows: dict[int, dict] = {}
        self._others: list[dict] = []       # rows of other work, written back as they were

    def load(self, keys: dict[int, str]) -> dict[int, dict]:
        """The stored rows whose key is ``keys[index]`` (what a rerun need not decide again)."""
        if not os.path.exists(self.path):
            return {}
        try:
            with open(self.path, encoding="utf-8") as fh:
                lines = fh.read().splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise (os_error_input(exc, self.path) if isinstance(exc, OSError) else InputError(
                "not a text file", file=self.path, fix="give another --results file")) from None
        for n, text in enumerate(lines, start=1):
            try:
                rec = json.loads(text)
                ok = isinstance(rec, dict) and isinstance(rec.get("index"), int) and \
                    isinstance(rec.get("key"), str) and isinstance(rec.get("result"), str)
            except ValueError:
                ok = False
            if not ok:
                raise InputError("not a results file of `checker batch`", file=self.path,
                                 where=str(n), fix="give another --results file (this one is "
                                 "not replaced), or remove it")
            if keys.get(rec["index"]) == rec["key"]:
                self._rows[rec["index"]] = rec
            else:
                self._others.append(rec)
        return dict(self._rows)

    @property
    def kept_from_other_work(self) -> int:
        """How many stored rows belong to other work (kept in the file, not used here)."""
        return len(self._others)

    def add(self, records: Iterable[dict]) -> None:
        """Store finished rows: the whole file (other work's rows first, as they were, then this
        batch's in csv order) rewritten through a temp file (atomic). A failure names the
        results file, never the temp file, and leaves the file as it was."""
        for rec in records:
            self._rows[rec["index"]] = rec
        tmp = f"{self.path}.tmp{os.getpid()}"
        try:
            with open(tmp, "w", encoding="utf-8") as fh:
                for rec in self._others:
                    fh.write(json.dumps(rec, sort_keys=True) + "\n")
                for k in sorted(self._rows):
                    fh.write(json.dumps(self._rows[k], sort_keys=True) + "\n")
                fh.flush()
                os.fsync(fh.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            if os.path.lexists(tmp) and not os.path.isdir(tmp):
                os.remove(tmp)
            raise os_error_input(exc, self.path) from None

    def lock(self):
        """The one-writer lock of this results file (a context manager)."""
        from checker.file_lock import FileLock

        return FileLock(self.path, what="this results file",
                        fix="wait for the other `checker batch` to finish, or give another "
                        "--results file")


def run_batch(items: list[BatchItem], emit: Callable[[dict], None], *,
              stored: dict[int, dict] | None = None, results: ResultsFile | None = None,
              extra: Callable[[dict], dict] | None = None, workers: int | None = 1,
              scheduler: str | None = None, progress: bool = False,
              no_cache: bool = False) -> int:
    """Decide ``items`` (less the ``stored`` ones), calling ``emit`` once per row in csv order
    (stored rows included); ``extra(rec)`` adds the fields a results row keeps (names, key).
    Returns how many rows were decided here."""
    from checker.runner import Job, chunked, run_job

    order = sorted(it.index for it in items)
    done: dict[int, dict] = dict(stored or {})
    todo = [it for it in items if it.index not in done]
    place = 0

    def flush() -> None:
        nonlocal place
        while place < len(order) and order[place] in done:
            emit(done[order[place]])
            place += 1

    def write(records: list[dict]) -> None:
        if extra is not None:
            records = [{**r, **extra(r)} for r in records]
        if results is not None:
            results.add(records)
        done.update((r["index"], r) for r in records)
        flush()

    flush()
    if todo:
        with checker_executor(workers, scheduler) as executor:
            run_job(Job("batch", _Spec(no_cache=no_cache), _setup, _work),
                    chunked(todo, 1), write, executor=executor, desc="batch",
                    progress=progress, unit="inst")
    return len(todo)
