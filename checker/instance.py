"""One VNN-COMP instance end to end (read, check, verify), and instances.csv files.

Front-end helper shared by ``checker verify``, ``checker batch`` and the VNN-COMP adaptor: it
reads the property (:mod:`checker.io.vnnlib`) before the network, so a malformed property fails
in milliseconds; checks that the property declares exactly the network's inputs and outputs;
and calls :func:`checker.verify.verify`. Nothing is decided here: the verdict, and the onnxruntime
confirmation behind every ``sat``, come from the engine. Heavy modules (the engine, onnx) are
imported on first use so that a front end's start-up stays cheap.
"""
from __future__ import annotations

import csv
import os
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

from checker.errors import InputError, token
from checker.options import MAX_SECONDS

__all__ = ["Instance", "Outcome", "outside_reason", "read_instances", "resolve_file",
           "run_instance"]


@dataclass(frozen=True)
class Instance:
    """A row of instances.csv: network, property, timeout (paths resolved)."""

    onnx: str
    vnnlib: str
    timeout_s: float
    line: int = 0


@dataclass
class Outcome:
    """Verdict word, seconds (reading + verifying), counterexample (x list, y list) or None."""

    result: str
    seconds: float
    counterexample: tuple[list[float], list[float]] | None = None
    stats: dict | None = None

    def as_json(self) -> dict:
        """The ``--json`` object of ``checker verify``."""
        cex = None
        if self.counterexample is not None:
            cex = {"X": self.counterexample[0], "Y": self.counterexample[1]}
        return {"result": self.result, "seconds": round(self.seconds, 4), "counterexample": cex}


def outside_reason(folder: str, rel: str, path: str | None = None) -> str | None:
    """Why the listed path ``rel`` (found as ``path``, if given) is not inside ``folder``; None
    when it is.

    Lexically: an absolute path, or ``..`` climbing out. Physically: the real path of the file
    (every link on the way resolved, a linked folder included) must lie under the real path of
    the folder, so a link inside a benchmark cannot make a reader open any other file.
    """
    norm = os.path.normpath(rel)
    if os.path.isabs(rel) or norm == ".." or norm.startswith(".." + os.sep):
        return f"path {token(rel, 40)} leaves the benchmark folder"
    if path is not None:
        root, real = os.path.realpath(folder), os.path.realpath(path)
        if os.path.commonpath([root, real]) != root:
            return (f"path {token(rel, 40)} is a link that leaves the benchmark folder "
                    f"(it resolves to {token(real, 60)})")
    return None


_INSIDE_FIX = ("list files inside the csv's folder, with paths relative to it (as VNN-COMP "
               "does); copy a linked file or folder into it instead of linking outside")


def resolve_file(folder: str, rel: str, what: str, where: str | None = None) -> str:
    """folder/rel, or folder/rel.gz when only the gzipped file exists (as benchmarks ship).

    A path that leaves the folder (absolute, climbing out with ``..``, or a link, or a path
    through a linked folder, whose real path is outside) is refused: a benchmark is its folder,
    and a listed path must not make the checker read any other file.
    """
    reason = outside_reason(folder, rel)
    if reason:
        raise InputError(f"{what} {reason}", file=where or folder, fix=_INSIDE_FIX)
    path = os.path.join(folder, rel)
    for cand in (path, path + ".gz"):
        if os.path.isfile(cand):
            reason = outside_reason(folder, rel, cand)
            if reason:
                raise InputError(f"{what} {reason}", file=where or folder, fix=_INSIDE_FIX)
            return cand
    raise InputError(f"{what} {token(rel, 60)} not found (nor .gz)", file=where or path,
                     fix="paths in instances.csv are relative to the csv's folder")


def read_instances(csv_path: str) -> list[Instance]:
    """Rows onnx,vnnlib,timeout of a VNN-COMP instances.csv, paths relative to its folder."""
    if not os.path.isfile(csv_path):
        raise InputError("file not found", file=csv_path, fix="give the benchmark's instances.csv")
    folder = os.path.dirname(os.path.abspath(csv_path))
    try:
        with open(csv_path, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"not a text CSV file ({type(exc).__name__})", file=csv_path,
                         fix="give the benchmark's instances.csv (UTF-8 text, "
                         "'onnx,vnnlib,timeout' per line)") from None
    out = []
    for n, row in enumerate(rows, start=1):
        row = [c.strip() for c in row]
        if not any(row) or row[0].startswith("#"):
            continue
        ascii_number = len(row) == 3 and re.fullmatch(r"[0-9.eE+-]+", row[2])  # float() takes '９'
        try:
            timeout = float(row[2]) if ascii_number else float("nan")
        except ValueError:
            timeout = float("nan")
        if len(row) != 3 or not timeout > 0:
            raise InputError(f"expected 'onnx,vnnlib,timeout' with a timeout > 0, got "
                             f"{len(row)} field(s) starting {token(row[0] if row else '')}",
                             file=csv_path, where=str(n),
                             fix="one instance per line, no header, as VNN-COMP writes them")
        if not timeout <= MAX_SECONDS:               # 1e400 reads as inf
            raise InputError(f"timeout {token(row[2])} is not a finite number of seconds <= "
                             f"{MAX_SECONDS:g}", file=csv_path, where=str(n),
                             fix="give the instance's timeout in seconds, e.g. 60")
        where = f"{csv_path}:{n}"
        out.append(Instance(resolve_file(folder, row[0], "network", where),
                            resolve_file(folder, row[1], "property", where), timeout, n))
    if not out:
        raise InputError("no instances listed", file=csv_path, fix="add onnx,vnnlib,timeout rows")
    return out


def run_instance(onnx_path: str, vnnlib_path: str, options, *,
                 load: Callable[[str], object] | None = None,
                 spec=None) -> Outcome:
    """Read (unless spec is given), check sizes, verify; InputError on bad input.

    ``options.timeout_s`` covers the whole call, reading included: a ``.gz`` input is first
    inflated against that budget (:mod:`checker.io.inflate`), and the engine gets what is
    left after reading (``timeout`` when nothing is)."""
    import dataclasses

    from checker.io.inflate import inflate_within
    from checker.io.vnnlib import check_sizes, read_vnnlib
    t0 = time.perf_counter()
    deadline = time.monotonic() + options.timeout_s

    def timed_out() -> Outcome:
        return Outcome("timeout", time.perf_counter() - t0, None, {"timeout_while": "reading"})

    for path in (vnnlib_path if spec is None else None, onnx_path):
        if path and str(path).endswith(".gz") and not inflate_within(path, deadline):
            return timed_out()
    if spec is None:
        spec = read_vnnlib(vnnlib_path)
    if load is None:
        from checker.io.onnx_graph import load_network as load
    from checker.io.onnx_precheck import precheck_onnx
    precheck_onnx(onnx_path)        # before converting: an unknown opset is never verified
    network = load(onnx_path)
    check_sizes(spec, network.n_inputs, network.n_outputs, vnnlib_path, onnx_path)
    from checker.verify import verify
    left = deadline - time.monotonic()
    if left <= 0:
        return timed_out()
    res = verify(network, spec, dataclasses.replace(options, timeout_s=left))
    cex = None
    if res.verdict.value == "sat" and res.counterexample is None:
        from checker.errors import SoundnessViolation
        raise SoundnessViolation("the engine answered sat without a counterexample")
    if res.counterexample is not None:
        x, y = res.counterexample
        cex = ([float(v) for v in x], [float(v) for v in y])
    return Outcome(res.verdict.value, time.perf_counter() - t0, cex, dict(res.stats))
