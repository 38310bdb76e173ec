"""The VNN-COMP adaptor: prepare an instance (convert + cache the network), run it, write results.

Called by ``prepare_instance.sh`` and ``run_instance.sh`` (same folder) as
``python -m checker.vnncomp prepare ONNX VNNLIB`` and
``python -m checker.vnncomp run ONNX VNNLIB RESULTS TIMEOUT [--started EPOCH]``.

Result file (the competition's format): first line ``sat``, ``unsat``, ``timeout``, ``unknown``
or ``error``; for ``sat`` the counterexample follows as ``((X_0 v)`` ... ``(Y_0 v))`` with every
input and every output, values printed with Python's shortest round-trip ``repr`` so they are
the exact float64 values onnxruntime confirmed. The file is written to a temporary sibling and
``os.replace``d, so a reader never sees half a result. ``.onnx.gz`` / ``.vnnlib.gz`` are read
directly.

Time: ``TIMEOUT`` covers the whole script; with ``--started`` (the shell's start time) the
engine gets what is left minus a small reserve for writing the result and exiting.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time

from checker.cli_args import OneLineParser
from checker.errors import InputError

__all__ = ["format_result", "write_result", "prepare", "run", "main"]

_RESERVE_S = 0.5                    # left for writing the result file and process exit


def format_result(result: str, counterexample: tuple[list[float], list[float]] | None) -> str:
    """The result file's text."""
    if result != "sat":
        return result + "\n"
    if counterexample is None:
        raise ValueError("a sat result needs its counterexample")
    x, y = counterexample
    pairs = [f"(X_{i} {v!r})" for i, v in enumerate(x)] + [f"(Y_{j} {v!r})"
                                                           for j, v in enumerate(y)]
    return "sat\n(" + "\n ".join(pairs) + ")\n"


def write_result(path: str, text: str) -> None:
    """Write text to path atomically (temporary file in the same folder, then os.replace).

    The file gets the mode the umask gives a new file (mkstemp's is 0600: a result is read by
    the organisers' harness, often as another user). A failure names ``path``, never the
    temporary file."""
    from checker.errors import os_error_input
    if os.path.isdir(path):
        raise InputError("the result path is a folder", file=path,
                         fix="pass the path of a result file, e.g. out/result.txt")
    folder = os.path.dirname(os.path.abspath(path))
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{os.path.basename(path)}.",
                                   suffix=".tmp")
    except OSError as exc:
        raise os_error_input(exc, path) from None
    try:
        from checker.io.modes import umask_mode
        umask_mode(fd)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise os_error_input(exc, path) from None
        raise


def prepare(onnx_path: str, vnnlib_path: str) -> None:
    """Parse the property and convert + cache the network (untimed in the competition)."""
    from checker.io.network_cache import load_network_cached
    from checker.io.vnnlib import check_sizes, read_vnnlib
    from checker.io.inflate import inflate_within
    from checker.io.onnx_precheck import precheck_onnx
    for path in (vnnlib_path, onnx_path):       # untimed, but a gzip bomb is refused
        if path.endswith(".gz"):
            inflate_within(path, math.inf)
    spec = read_vnnlib(vnnlib_path)
    precheck_onnx(onnx_path)
    net = load_network_cached(onnx_path)        # a rejected entry is rebuilt here
    check_sizes(spec, net.n_inputs, net.n_outputs, vnnlib_path, onnx_path)


def run(onnx_path: str, vnnlib_path: str, results: str, timeout_s: float,
        started: float | None = None, device: str = "cpu") -> str:
    """Decide the instance and write the result file; returns the verdict word."""
    from checker.instance import run_instance
    from checker.io.network_cache import load_network_cached
    from checker.options import VerifyOptions
    if not os.path.isdir(os.path.dirname(os.path.abspath(results))):
        raise InputError("the folder of the result file does not exist", file=results,
                         fix="create it, or pass another RESULTS path")
    if os.path.isdir(results):
        raise InputError("the result path is a folder", file=results,
                         fix="pass the path of a result file, e.g. out/result.txt")
    spent = max(0.0, time.time() - started) if started else 0.0
    budget = max(timeout_s - spent - _RESERVE_S, 0.05)
    out = run_instance(onnx_path, vnnlib_path, VerifyOptions(timeout_s=budget, device=device),
                       load=load_network_cached)
    write_result(results, format_result(out.result, out.counterexample))
    return out.result


def _parser() -> argparse.ArgumentParser:
    """prepare / run sub-commands."""
    p = OneLineParser(prog="python -m checker.vnncomp",
                                description="VNN-COMP adaptor (called by the .sh scripts).")
    sub = p.add_subparsers(dest="command", required=True)
    a = sub.add_parser("prepare", help="parse the property, convert and cache the network")
    a.add_argument("onnx")
    a.add_argument("vnnlib")
    b = sub.add_parser("run", help="decide the instance and write RESULTS")
    b.add_argument("onnx")
    b.add_argument("vnnlib")
    b.add_argument("results")
    b.add_argument("timeout", type=float)
    b.add_argument("--started", type=float, help="epoch seconds when the script started")
    b.add_argument("--device", choices=["cpu", "cuda"], default="cpu")
    return p


def main(argv: list[str] | None = None) -> int:
    """Exit 0 with a verdict written; 2 for bad input (``error`` written for run)."""
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:
        return int(exc.code or 0)
    try:
        if args.command == "prepare":
            prepare(args.onnx, args.vnnlib)
        else:
            from checker.options import MAX_SECONDS
            if not (math.isfinite(args.timeout) and 0 < args.timeout <= MAX_SECONDS):
                raise InputError(f"TIMEOUT must be a finite number of seconds > 0 and <= "
                                 f"{MAX_SECONDS:g}, got {args.timeout}", where="TIMEOUT",
                                 fix="pass the per-instance timeout in seconds")
            run(args.onnx, args.vnnlib, args.results, args.timeout, args.started, args.device)
        return 0
    except (InputError, OSError) as exc:
        if isinstance(exc, OSError):
            from checker.errors import os_error_input
            exc = os_error_input(exc)
        print(f"checker: error: {exc.one_line()}", file=sys.stderr)
        if args.command == "run":
            try:
                write_result(args.results, "error\n")
            except InputError:          # the folder cannot take it: the line above says why
                pass
        return 2
