"""`make bench` section: wall time of the fixed-frequency baseline per frequency (issue 5).

Target: each frequency on the full 128x128 grid in <= 15 min on 2 cores. A full-grid run of all
four frequencies takes longer than a bench should on a shared machine, so by default each
frequency runs on a SLICE of the grid (every ``STRIDE``-th cell, spread over the whole grid) as a
whole ``reach run --hz F --control-bounds sampled --workers 2`` process, and the full-grid time is
extrapolated linearly in the number of cells (per-cell work is independent; the fixed start-up
cost is measured separately by a 1-cell run and not scaled; the per-cell part is the sum of the
cells' own seconds recorded in the store, divided by the 2 workers, so start-up noise cannot make
it negative). Set ``BENCH_BASELINE_FULL=1`` to
time the full grid instead. The sound control bounds are timed on a few cells and extrapolated
the same way. Needs ../shared/taxinet/AllInOne.onnx (skipped with a note otherwise).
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
STRIDE = int(os.environ.get("BENCH_BASELINE_STRIDE", "64"))     # 256 cells per frequency
FREQS = (1, 2, 10, 100)


def _reach(args: list[str]) -> float:
    """Wall time of one `reach` process (its own interpreter)."""
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "reach.cli", *args, "--no-progress"], check=True,
                   cwd=ROOT, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _cell_seconds(run_dir: str) -> float:
    """Sum of the per-cell seconds a run recorded (control bounds share + one period)."""
    from reach.store import RunStore

    with RunStore.open(run_dir) as st:
        return float(sum(float(s.get("seconds", 0.0)) for s in st.all_stats()))


def _spec(stride: int) -> str:
    """Every stride-th cell as a comma list."""
    return ",".join(str(k) for k in range(0, N_CELLS, stride))


def run() -> str:
    """Markdown section with the per-frequency wall times."""
    head = "## baseline (fixed frequency, issue 5)\n\n"
    if not NET.exists():
        return head + f"skipped: {NET} not present.\n"
    full = os.environ.get("BENCH_BASELINE_FULL") == "1"
    stride = 1 if full else STRIDE
    cells = len(range(0, N_CELLS, stride))
    lines = [head, f"`reach run --hz F --control-bounds sampled --workers 2` on "
             f"{'the full grid' if full else f'{cells} cells (every {stride}th of 16384)'}, "
             f"AllInOne.onnx, {os.cpu_count()} cores (shared with other jobs: noisy).\n",
             "| frequency | cells | wall [s] | start-up [s] | cell-seconds / worker | "
             "full grid [min] | target |", "|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for hz in FREQS:
            base = ["run", "--network", str(NET), "--hz", str(hz), "--control-bounds",
                    "sampled", "--workers", "2"]
            t1 = _reach(base + ["--out", f"{tmp}/one{hz}", "--cells", "0"])
            t = _reach(base + ["--out", f"{tmp}/hz{hz}", "--cells", _spec(stride)])
            per_cell = _cell_seconds(f"{tmp}/hz{hz}") / cells / 2      # 2 workers
            est = t if full else t1 + per_cell * N_CELLS
            kind = "measured" if full else "extrapolated"
            lines.append(f"| {hz} Hz | {cells} | {t:.1f} | {t1:.1f} | {per_cell * cells:.1f} | "
                         f"{est / 60:.1f} ({kind})"
                         f" | {'ok' if est <= 900 else 'MISSED'} (<= 15 min) |")
        ts = _reach(["run", "--network", str(NET), "--hz", "10", "--control-bounds", "sound",
                     "--cb-max-boxes", "100", "--workers", "1", "--out", f"{tmp}/sound",
                     "--cells", "8256,8257"])
    lines.append(f"\nSound control bounds (checker CROWN + input branch and bound, budget 100 "
                 f"boxes per cell and direction, 1 worker): {ts:.1f} s for 2 cells including "
                 f"start-up, i.e. about {ts / 2 * N_CELLS / 3600:.1f} h for the full grid on one"
                 f" core at that budget; at the default 0.05 deg tolerance a cell of "
                 f"AllInOne.onnx needs thousands of boxes, so full-grid sound bounds do not fit "
                 f"this machine (see the report).\n")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
