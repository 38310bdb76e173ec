"""The run layer: local process pool against a Dask LocalCluster, and how far one writer goes.

1. Engine overhead: the same slice of ``RUN_LAYER_BENCH_CELLS`` cells (default 2048, spread
   evenly over the 128 x 128 grid) of the ∞ Hz run on the paper's network, once with
   ``--workers 2`` (local pool) and once with ``--scheduler local:2`` (a ``LocalCluster`` of 2
   worker processes), each as a whole ``reach run`` subprocess, back to back. Target: wall
   ratio Dask / pool <= 1.15. Both stores are compared cell by cell (model and bookkeeping
   without timings): they must be identical.
2. The single writer: the client stores one chunk (32 cells) per SQLite transaction. Chunks of
   the run's own records are written into a fresh store as fast as possible (``put_records``,
   what the drain loop does per finished chunk); chunks per second, against the rate at which
   100 nodes of 16 cores would return chunks at the measured CPU seconds per cell.
"""
from __future__ import annotations

import json
import os
import resource
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_ONNX = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"
CHUNK = 32          # reach run's default --chunk-cells


def _cells_spec(n: int) -> tuple[str, int]:
    step = 16384 / n
    ids = sorted({int(i * step + step / 2) for i in range(n)})
    return ",".join(map(str, ids)), len(ids)


def _reach_run(out: str, spec: str, executor: list[str]) -> dict:
    cmd = [sys.executable, "-m", "reach.cli", "run", "--network", str(PAPER_ONNX), "--out", out,
           "--cells", spec, "--no-progress", *executor]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"reach run failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    return {"wall": wall, "cpu": cpu, "load": load, "stdout": proc.stdout.strip()}


def _rows(run_dir: str) -> list[tuple]:
    con = sqlite3.connect(os.path.join(run_dir, "reach.sqlite"))
    out = []
    for k, h, model, stats in con.execute("SELECT k, options_hash, model, stats FROM cells "
                                          "ORDER BY k"):
        s = json.loads(stats)
        s.pop("seconds", None)
        out.append((k, h, model, json.dumps(s, sort_keys=True)))
    con.close()
    return out


def _writer_chunks_per_s(run_dir: str, seconds: float = 5.0) -> tuple[float, float, int]:
    """Chunks of 32 of this run's records into a fresh store (one transaction per chunk): per
    second of wall time and per CPU-second of the writer (neighbours on a shared machine slow
    the first, hardly the second); bytes of model JSON per cell."""
    from reach.cells import CellRecord
    from reach.store import RunStore

    con = sqlite3.connect(os.path.join(run_dir, "reach.sqlite"))
    recs = [CellRecord(k, json.loads(m), json.loads(s))
            for k, m, s in con.execute("SELECT k, model, stats FROM cells ORDER BY k")]
    con.close()
    size = sum(len(json.dumps(r.model)) for r in recs) / len(recs)
    with tempfile.TemporaryDirectory() as tmp, RunStore.open(tmp, create=True) as st:
        n, t0, c0 = 0, time.perf_counter(), time.process_time()
        while time.perf_counter() - t0 < seconds:
            # chunk n: the run's records in turn, as new rows (a growing store, like a run)
            chunk = [recs[(n * CHUNK + j) % len(recs)] for j in range(CHUNK)]
            st.put_records([CellRecord(n * CHUNK + j, r.model, r.stats)
                            for j, r in enumerate(chunk)], "h")
            n += 1
        return (n / (time.perf_counter() - t0), n / (time.process_time() - c0), int(size))


def run() -> str:
    """The Markdown section of BENCHMARKS.md."""
    head = "## run layer: local pool against Dask, and the single writer\n\n"
    if not PAPER_ONNX.exists():
        return head + "skipped: ../shared/taxinet/AllInOne.onnx not present\n"
    spec, n = _cells_spec(int(os.environ.get("RUN_LAYER_BENCH_CELLS", "2048")))
    with tempfile.TemporaryDirectory() as tmp:
        pool_dir, dask_dir = os.path.join(tmp, "pool"), os.path.join(tmp, "dask")
        pool = _reach_run(pool_dir, spec, ["--workers", "2"])
        dask = _reach_run(dask_dir, spec, ["--scheduler", "local:2"])
        a, b = _rows(pool_dir), _rows(dask_dir)
        identical = a == b and len(a) == n
        writer_wall, writer, model_bytes = _writer_chunks_per_s(pool_dir)
    ratio = dask["wall"] / pool["wall"]
    cpu_per_cell = pool["cpu"] / n                   # CPU seconds per cell, whole tree
    cores = 100 * 16
    needed = cores / (CHUNK * cpu_per_cell)          # chunks per second 100 nodes return
    table = [
        "| figure | `--workers 2` (local pool) | `--scheduler local:2` (Dask) |",
        "|---|---|---|",
        f"| load average at start | {pool['load']:.1f} | {dask['load']:.1f} |",
        f"| wall time | {pool['wall']:.1f} s | {dask['wall']:.1f} s |",
        f"| CPU time, client and workers | {pool['cpu']:.1f} s | {dask['cpu']:.1f} s |",
        f"| wall ratio Dask / pool | | {ratio:.3f} (target <= 1.15: "
        f"{'met' if ratio <= 1.15 else 'NOT met'}) |",
        f"| stores cell by cell | | {'identical' if identical else 'DIFFERENT'} ({n} cells) |",
    ]
    scale = (f"Single writer (`RunStore.put_records`, one transaction per chunk of {CHUNK} "
             f"cells, {model_bytes} bytes of model JSON per cell, WAL, synchronous=NORMAL): "
             f"{writer_wall:.0f} chunks per second of wall time on this busy machine, "
             f"{writer:.0f} chunks per CPU-second of the writer ({writer * CHUNK:.0f} cells), "
             "which is what an otherwise idle client takes. 100 nodes x 16 cores at the measured "
             f"{cpu_per_cell * 1000:.0f} CPU-ms per cell return {needed:.0f} chunks/s, "
             f"{100 * needed / writer:.0f} % of what the writer takes; it would saturate "
             f"at about {writer / needed * 100:.0f} such nodes (more cores per chunk: raise "
             "--chunk-cells).")
    return (head + f"`reach run --network ../shared/taxinet/AllInOne.onnx --cells SLICE` "
            f"(paper options) on {n} cells spread evenly over the grid, as whole subprocesses, "
            "back to back on a shared 2-core machine.\n\n" + "\n".join(table) + "\n\n" + scale
            + f"\n\nCLI said: pool: `{pool['stdout']}`; Dask: `{dask['stdout']}`\n")


if __name__ == "__main__":
    print(run())
