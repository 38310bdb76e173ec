"""The run layer: local process pool against a Dask LocalCluster, and how far one writer goes.

1. Engine overhead: the same slice of ``RUN_LAYER_BENCH_CELLS`` cells (default 2048, spread
   evenly over the 128 x 128 grid) of the ∞ Hz run on the paper's network, once with
   ``--workers 2`` (local pool) and once with ``--scheduler local:2`` (a ``LocalCluster`` of 2
   worker processes), each as a whole ``reach run`` subprocess, back to back. Target: wall
   ratio Dask / pool <= 1.15. Both stores are compared cell by cell (model and bookkeeping
   without timings): they must be identical.
2. The single writer: the client stores one chunk (32 cells) per SQLite transaction. Synthetic
   chunks (the run's own records replayed as new rows of a growing store) are fed through the
   run layer's drain loop (:func:`checker.runner.drain`, with an executor that hands them over
   at once, so only the client's side is timed) into ``RunStore.put_records``: chunks per
   second the drain and the writer take, against the rate at which 100 nodes of 16 cores would
   return chunks at the measured CPU seconds per cell.

``RUN_LAYER_BENCH_CELLS`` (default 2048) sets the slice; ``RUN_LAYER_BENCH_HZ=1`` runs the
cheaper 1 Hz baseline with sampled control bounds on it instead of the ∞ Hz method (for a
machine too busy for the ∞ Hz slice; the section says which ran).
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
    cmd = [sys.executable, "-m", "reach.cli.main", "run", "--network", str(PAPER_ONNX), "--out", out,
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
    return {"wall": wall, "cpu": cpu, "load": load, "load_end": os.getloadavg()[0],
            "stdout": proc.stdout.strip()}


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


class _Replay:
    """An executor whose chunks are already finished: the drain loop's side alone is timed."""

    workers = 1
    description = "replay of finished chunks"

    def __init__(self, chunks: list) -> None:
        self._chunks = chunks

    def run(self, job, chunks):
        """Each prepared chunk's records at once."""
        yield from self._chunks

    def close(self) -> None:
        """Nothing to stop."""


def _writer_chunks_per_s(run_dir: str, n_chunks: int = 600) -> tuple[float, float, int]:
    """``n_chunks`` synthetic chunks of 32 records through the drain loop into a fresh store
    (one transaction per chunk): per second of wall time and per CPU-second of the client
    (neighbours on a shared machine slow the first, hardly the second); bytes of model JSON per
    cell."""
    from checker.runner import drain
    from reach.base.cells import CellRecord
    from reach.store.run_store import RunStore

    con = sqlite3.connect(os.path.join(run_dir, "reach.sqlite"))
    recs = [CellRecord(k, json.loads(m), json.loads(s))
            for k, m, s in con.execute("SELECT k, model, stats FROM cells ORDER BY k")]
    con.close()
    size = sum(len(json.dumps(r.model)) for r in recs) / len(recs)
    # chunk n: the run's records in turn, as new rows (a growing store, like a run)
    chunks = [[CellRecord(n * CHUNK + j, recs[(n * CHUNK + j) % len(recs)].model,
                          recs[(n * CHUNK + j) % len(recs)].stats) for j in range(CHUNK)]
              for n in range(n_chunks)]
    with tempfile.TemporaryDirectory() as tmp, RunStore.open(tmp, create=True) as st:
        c0 = time.process_time()
        rep = drain(_Replay(chunks), None, chunks, lambda r: st.put_records(r, "h"),
                    progress=False)
        cpu = time.process_time() - c0
    return rep.chunks / rep.seconds, rep.chunks / cpu, int(size)


def run() -> str:
    """The Markdown section of BENCHMARKS.md."""
    head = "## run layer: local pool against Dask, and the single writer\n\n"
    if not PAPER_ONNX.exists():
        return head + "skipped: ../shared/taxinet/AllInOne.onnx not present\n"
    spec, n = _cells_spec(int(os.environ.get("RUN_LAYER_BENCH_CELLS", "2048")))
    hz = os.environ.get("RUN_LAYER_BENCH_HZ", "")
    method = ["--hz", hz, "--control-bounds", "sampled"] if hz else []
    what = f"`--hz {hz} --control-bounds sampled` (the cheap baseline)" if hz else \
        "the ∞ Hz method, paper options"
    with tempfile.TemporaryDirectory() as tmp:
        pool_dir, dask_dir = os.path.join(tmp, "pool"), os.path.join(tmp, "dask")
        pool = _reach_run(pool_dir, spec, [*method, "--workers", "2"])
        dask = _reach_run(dask_dir, spec, [*method, "--scheduler", "local:2"])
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
        f"| load average (1 min) at start / end | {pool['load']:.1f} / {pool['load_end']:.1f} "
        f"| {dask['load']:.1f} / {dask['load_end']:.1f} |",
        f"| wall time | {pool['wall']:.1f} s | {dask['wall']:.1f} s |",
        f"| CPU time, client and workers | {pool['cpu']:.1f} s | {dask['cpu']:.1f} s |",
        f"| wall ratio Dask / pool | | {ratio:.3f} (target <= 1.15: "
        f"{'met' if ratio <= 1.15 else 'NOT met'}) |",
        f"| stores cell by cell | | {'identical' if identical else 'DIFFERENT'} ({n} cells) |",
    ]
    scale = (f"Single writer (600 synthetic chunks through the drain loop into "
             f"`RunStore.put_records`, one transaction per chunk of {CHUNK} "
             f"cells, {model_bytes} bytes of model JSON per cell, WAL, synchronous=NORMAL): "
             f"{writer_wall:.0f} chunks per second of wall time on this busy machine, "
             f"{writer:.0f} chunks per CPU-second of the client ({writer * CHUNK:.0f} cells), "
             "which is what an otherwise idle client takes. 100 nodes x 16 cores at the measured "
             f"{cpu_per_cell * 1000:.0f} CPU-ms per cell return {needed:.0f} chunks/s, "
             f"{100 * needed / writer:.0f} % of what the writer takes; it would saturate "
             f"at about {writer / needed * 100:.0f} such nodes (more cores per chunk: raise "
             "--chunk-cells).")
    return (head + f"`reach run --network ../shared/taxinet/AllInOne.onnx --cells SLICE` "
            f"({what}) on {n} cells spread evenly over the grid, as whole subprocesses, "
            "back to back in one command on a shared 2-core machine.\n\n" + "\n".join(table)
            + "\n\n" + scale            + f"\n\nCLI said: pool: `{pool['stdout']}`; Dask: `{dask['stdout']}`\n")


if __name__ == "__main__":
    print(run())
