#!/usr/bin/env python3
"""generate_properties.py SEED: draw this benchmark's instances.csv from its pool (VNN-COMP rule).

Standalone (Python standard library, numpy and onnx only). ``vnngen export`` copies this file
into every benchmark folder as ``generate_properties.py``; vnngen's own selection imports it, so
the folder and the exporter use one and the same code.

The folder's ``pool.csv`` lists every exported instance (``onnx,vnnlib,timeout``, no header).
``python generate_properties.py SEED`` shuffles the pool with ``numpy.random.default_rng(SEED)``,
keeps instances in that order while the timeouts sum to at most 6 hours (21600 s, the
competition's limit), and writes them, in pool order, to ``instances.csv`` (through a temporary
file and ``os.replace``). The same seed always gives the same file; the vnnlib and onnx files are
fixed by the exporter and only checked here (present, networks load with ``onnx.checker``).
"""
from __future__ import annotations

import csv
import gzip
import os
import sys

import numpy as np

BUDGET_S = 6 * 3600.0


def read_pool(folder: str) -> list[tuple[str, str, float]]:
    """Rows (onnx, vnnlib, timeout) of ``pool.csv``."""
    path = os.path.join(folder, "pool.csv")
    rows = []
    with open(path, newline="", encoding="utf-8") as fh:
        for n, row in enumerate(csv.reader(fh), start=1):
            if len(row) != 3:
                raise ValueError(f"{path}:{n}: expected onnx,vnnlib,timeout")
            rows.append((row[0], row[1], float(row[2])))
    return rows


def select(rows: list[tuple[str, str, float]], seed: int,
           budget_s: float = BUDGET_S) -> list[tuple[str, str, float]]:
    """A seeded selection of rows whose timeouts sum to at most ``budget_s``, in pool order."""
    order = np.random.default_rng(int(seed)).permutation(len(rows))
    chosen, total = [], 0.0
    for k in order:
        t = rows[int(k)][2]
        if total + t <= budget_s:
            chosen.append(int(k))
            total += t
    return [rows[k] for k in sorted(chosen)]


def _existing(folder: str, rel: str) -> str:
    """The file of a listed path, or its ``.gz`` (benchmarks gzip large files)."""
    for cand in (rel, rel + ".gz"):
        if os.path.isfile(os.path.join(folder, cand)):
            return os.path.join(folder, cand)
    raise FileNotFoundError(f"{os.path.join(folder, rel)} (or .gz) is missing")


def check_files(folder: str, rows: list[tuple[str, str, float]]) -> None:
    """Every listed file exists; every listed network passes onnx.checker."""
    import onnx
    for net in sorted({r[0] for r in rows}):
        path = _existing(folder, net)
        if path.endswith(".gz"):
            with gzip.open(path, "rb") as fh:
                model = onnx.load_from_string(fh.read())
        else:
            model = onnx.load(path)
        onnx.checker.check_model(model)
    for r in rows:
        _existing(folder, r[1])


def write_instances(folder: str, rows: list[tuple[str, str, float]]) -> str:
    """Write ``instances.csv`` atomically; returns its path."""
    path = os.path.join(folder, "instances.csv")
    tmp = path + ".tmp"
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        for onnx_path, vnnlib_path, timeout in rows:
            fh.write(f"{onnx_path},{vnnlib_path},{timeout:g}\n")
    os.replace(tmp, path)
    return path


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``generate_properties.py SEED``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not args[0].isdigit():
        print("usage: python generate_properties.py SEED   (SEED: an integer >= 0)",
              file=sys.stderr)
        return 2
    folder = os.path.dirname(os.path.abspath(__file__))
    # this script sits beside the benchmark's onnx/ folder, which would shadow the onnx package
    sys.path[:] = [p for p in sys.path if os.path.abspath(p or os.curdir) != folder]
    rows = select(read_pool(folder), int(args[0]))
    check_files(folder, rows)
    path = write_instances(folder, rows)
    total = sum(r[2] for r in rows)
    print(f"{path}: {len(rows)} instances, timeouts sum to {total:g} s (limit {BUDGET_S:g} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
