"""`make bench` section: wall time of the fixed-frequency baseline per frequency.

Target: each frequency on the full 128x128 grid in <= 15 min on 2 cores. A full-grid run of all
four frequencies takes longer than a bench should, so by default each frequency runs on a SLICE
of the grid (every ``STRIDE``-th cell, spread over the whole grid) as a whole ``reach run --hz F
--workers 2`` process, and the full-grid time is extrapolated linearly in the number of cells
(per-cell work is independent; the fixed start-up cost is measured separately by a 1-cell run
and not scaled; the per-cell part is the sum of the cells' own seconds recorded in the store,
divided by the 2 workers, so start-up noise cannot make it negative). ``BENCH_BASELINE_FULL=1``
times the full grid instead.

Rows: (1) the paper's sampled control bounds, each frequency on its own; (2) the sound control
bounds with their default options (tolerance 0.05 deg, 700 boxes per cell and side, 2x2 blocks
sharing a tree, so the slice is whole blocks): computed
once in the 1 Hz run, then reused by 2, 10 and 100 Hz (``--control-bounds-from``: the bounds do
not depend on the frequency); (3) the sound bounds' two engines on the same cells in the same
command (compiled ``checker.crown_jit`` against ``--cb-engine numpy``), as a ratio.
Needs ../shared/taxinet/AllInOne.onnx (skipped with a note otherwise).
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NET = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"
N_CELLS = 128 * 128
STRIDE = int(os.environ.get("BENCH_BASELINE_STRIDE", "64"))     # 64 blocks = 256 cells
ENGINE_STRIDE = int(os.environ.get("BENCH_BASELINE_ENGINE_STRIDE", "512"))   # 8 blocks, 32 cells
FREQS = (1, 2, 10, 100)


def _reach(args: list[str]) -> float:
    """Wall time of one `reach` process (its own interpreter)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "reach.cli.main", *args, "--no-progress"], check=True,
                   cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _cell_seconds(run_dir: str) -> float:
    """Sum of the per-cell seconds a run recorded (control bounds share + one period)."""
    from reach.store.run_store import RunStore

    with RunStore.open(run_dir) as st:
        return float(sum(float(s.get("seconds", 0.0)) for s in st.all_stats()))


def _cells(stride: int) -> list[int]:
    """1 in ``stride`` aligned 2 x 2 blocks of the grid (a fixed random pick), their cells.

    Whole blocks, because the sound bounds share one branch-and-bound tree per 2 x 2 block
    (``--cb-block-side``, default 2): every stride-th *cell* would leave each cell alone."""
    import numpy as np

    side = int(round(N_CELLS ** 0.5))
    n_blocks = N_CELLS // 4
    picks = np.sort(np.random.default_rng(0).choice(n_blocks, max(1, n_blocks // stride),
                                                    replace=False))   # spread, reproducible
    out = []
    for b in picks:
        bi, bj = divmod(int(b), side // 2)
        out += [(2 * bi + a) * side + 2 * bj + c for a in (0, 1) for c in (0, 1)]
    return out


def _spec(stride: int) -> str:
    """:func:`_cells` as a comma list."""
    return ",".join(str(k) for k in _cells(stride))


def _row(label: str, cells: int, wall: float, startup: float, run_dir: str, full: bool) -> str:
    """One table row, with the full-grid estimate."""
    per_cell = _cell_seconds(run_dir) / cells / 2      # 2 workers
    est = wall if full else startup + per_cell * N_CELLS
    kind = "measured" if full else "extrapolated"
    return (f"| {label} | {cells} | {wall:.1f} | {startup:.1f} | {per_cell * cells:.1f} | "
            f"{est / 60:.1f} ({kind}) | {'ok' if est <= 900 else 'MISSED'} (<= 15 min) |")


def run() -> str:
    """Markdown section with the per-frequency wall times."""
    head = "## baseline (fixed frequency)\n\n"
    if not NET.exists():
        return head + f"skipped: {NET} not present.\n"
    full = os.environ.get("BENCH_BASELINE_FULL") == "1"
    stride = 1 if full else STRIDE
    cells = len(_cells(stride))
    where = "the full grid" if full else (f"{cells} cells (1 in {stride} of the 2x2 blocks "
                                          "of the 128x128 grid, a fixed random pick)")
    lines = [head, f"`reach run --hz F --workers 2` on {where}, AllInOne.onnx, "
             f"{os.cpu_count()} cores, `OPENBLAS_NUM_THREADS=1`.\n",
             "| run | cells | wall [s] | start-up [s] | cell-seconds / worker | "
             "full grid [min] | target |", "|---|---|---|---|---|---|---|"]
    base = ["run", "--network", str(NET), "--workers", "2"]
    with tempfile.TemporaryDirectory() as tmp:
        for hz in FREQS:
            args = base + ["--hz", str(hz), "--control-bounds", "sampled"]
            t1 = _reach(args + ["--out", f"{tmp}/one{hz}", "--cells", "0"])
            t = _reach(args + ["--out", f"{tmp}/hz{hz}", "--cells", _spec(stride)])
            lines.append(_row(f"{hz} Hz, sampled bounds (unsound)", cells, t, t1,
                              f"{tmp}/hz{hz}", full))
        for hz in FREQS:
            args = base + ["--hz", str(hz)]
            if hz != FREQS[0]:
                args += ["--control-bounds-from", f"{tmp}/sound{FREQS[0]}"]
            t1 = _reach(args + ["--out", f"{tmp}/sone{hz}", "--cells", "0"])
            t = _reach(args + ["--out", f"{tmp}/sound{hz}", "--cells", _spec(stride)])
            label = (f"{hz} Hz, sound bounds computed" if hz == FREQS[0] else
                     f"{hz} Hz, sound bounds reused")
            lines.append(_row(label, cells, t, t1, f"{tmp}/sound{hz}", full))
        spec = _spec(ENGINE_STRIDE)
        n_eng = len(_cells(ENGINE_STRIDE))
        eng = {}
        for engine in ("auto", "numpy"):
            eng[engine] = _reach(base + ["--hz", "1", "--cb-engine", engine, "--out",
                                         f"{tmp}/eng_{engine}", "--cells", spec])
    lines.append(
        f"\nSound control bounds, compiled engine against numpy on the same {n_eng} cells "
        f"(`reach run --hz 1 --cb-engine auto|numpy`, whole processes): {eng['auto']:.1f} s "
        f"against {eng['numpy']:.1f} s, **{eng['numpy'] / eng['auto']:.2f}x**. The compiled "
        "path is also the better algorithm (one tree per 2x2 block from a latent grid, bounds "
        "handed from box to half, a second output relaxation), so this ratio is engine and "
        "algorithm together. "
        "A frequency run from scratch costs its 'computed' row; the other frequencies reuse "
        "the bounds.\n")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
