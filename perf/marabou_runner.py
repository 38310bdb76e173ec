"""Decide one VNN-COMP instance with Marabou (maraboupy), for the benches only.

``python -m perf.marabou_runner NET.onnx PROP.vnnlib TIMEOUT_S`` prints Marabou's verdict as the
last line of stdout: ``sat``, ``unsat``, ``timeout`` or ``unknown`` (anything else Marabou says,
or an exception, is ``unknown`` with a reason on stderr). Marabou reads the ONNX file and the
VNN-LIB 1.0 property itself (``MarabouCore.loadProperty``); one worker, the same time limit as
the checker. Marabou's own output is silenced (it prints per-query statistics to stdout).

maraboupy is a bench dependency (``requirements-bench.lock``), never a run-time one: nothing in
``checker/`` imports this module.
"""
from __future__ import annotations

import contextlib
import os
import sys


@contextlib.contextmanager
def _silenced():
    """Point file descriptors 1 and 2 at /dev/null (Marabou's C++ code prints directly)."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def decide(onnx_path: str, vnnlib_path: str, timeout_s: int) -> str:
    """Marabou's verdict word on one instance."""
    import warnings
    with warnings.catch_warnings():           # parsers for NNet/TF it does not need
        warnings.simplefilter("ignore")
        from maraboupy import Marabou
    with _silenced():
        net = Marabou.read_onnx(onnx_path)
        opts = Marabou.createOptions(timeoutInSeconds=int(timeout_s), verbosity=0, numWorkers=1)
        code, _, _ = net.solve(verbose=False, options=opts, propertyFilename=vnnlib_path)
    code = code.strip().lower()
    return code if code in ("sat", "unsat", "timeout") else f"unknown"


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print("usage: python -m perf.marabou_runner NET.onnx PROP.vnnlib TIMEOUT_S",
              file=sys.stderr)
        return 2
    try:
        print(decide(argv[0], argv[1], int(float(argv[2]))))
    except Exception as exc:  # a tool failure is a finding of the bench, reported as unknown
        print(f"marabou failed: {type(exc).__name__}: {str(exc)[:200]}", file=sys.stderr)
        print("unknown")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
