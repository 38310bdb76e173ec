"""`make bench` section: the branching rule of the sound control bounds.

The sound control bounds bisect each box along the dimension of largest |gradient| x width,
and fall back to the dimension widest relative to the cell after ``--cb-stuck-splits`` splits
in a row that did not narrow the box's gap (see ``reach.engine.bounds.control_bounds._split_dims``).
This section runs ``reach run --hz 1`` at 2000 boxes per cell and side, a tree per cell (the
defaults before 2x2 blocks; ``--cb-max-boxes 2000 --cb-block-side 1``,
tolerance 0.05 deg) once per rule on the same 64 cells, each a whole process with 2 workers,
and reports per side the gap ``bound - best value found`` (how far the sound bound may lie above
the true extreme), the cells within tolerance, the boxes bounded and the wall time.

Cells: ``HARD`` = the 16 cells whose upper bound lay furthest above the values seen in the
full-grid default run (``runs/sound_default/hz1``, rule 1), ``RANDOM`` = 48 cells drawn with
``numpy.random.default_rng(5)``. Needs ../shared/taxinet/AllInOne.onnx (skipped otherwise).
"""
from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
NET = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"
HARD = (9389, 6013, 5886, 10494, 7652, 6140, 10621, 13586, 7528, 5325, 9519, 7779, 9646, 10024,
        13193, 13060)
RANDOM = (16, 7661, 2142, 3836, 10855, 10671, 1052, 3062, 5922, 1894, 7116, 13055, 14691, 9099,
          3123, 14798, 11080, 15941, 16342, 370, 10299, 13201, 2433, 4671, 16010, 6678, 14410,
          6423, 9338, 4543, 4446, 13152, 15707, 4307, 4617, 2908, 10958, 6267, 10281, 8071,
          10902, 12273, 881, 740, 995, 8421, 13818, 797)
RULES = (1, 2)
TOLERANCE = 0.05


def _run(out: str, rule: int) -> float:
    """Wall time of one `reach run --hz 1 --cb-stuck-splits rule` process."""
    cells = ",".join(str(k) for k in HARD + RANDOM)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "reach.cli.main", "run", "--network", str(NET), "--hz", "1",
                    "--cb-stuck-splits", str(rule), "--cb-max-boxes", "2000",
                    "--cb-block-side", "1", "--cells", cells, "--workers", "2",
                    "--out", out, "--no-progress"], check=True, cwd=ROOT,
                   stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def _gaps(run_dir: str) -> tuple[np.ndarray, np.ndarray]:
    """(gap above the best value of the max side, same of the min side) per stored cell."""
    from reach.store.run_store import RunStore

    with RunStore.open(run_dir) as st:
        models = list(st.cells(st.meta()["options_hash"]))
    b = np.array([m["control_bounds"] for m in models])
    s = np.array([m["control_bounds_sampled"] for m in models])
    return b[:, 1] - s[:, 1], s[:, 0] - b[:, 0]


def _describe(g: np.ndarray) -> str:
    """median | mean | max gap | cells within tolerance (four table cells)."""
    within = int(np.sum(g <= TOLERANCE + 1e-9))
    return f"{np.median(g):.2f} | {g.mean():.2f} | {g.max():.2f} | {within} / {g.size}"


def run() -> str:
    """Markdown section comparing the rules."""
    head = "## branching rule of the sound control bounds\n"
    if not NET.exists():
        return head + f"skipped: {NET} not present.\n"
    lines = [head, f"`reach run --hz 1 --cb-stuck-splits N --cb-max-boxes 2000 --cb-block-side 1 "
             f"--workers 2` on {len(HARD)} hard + {len(RANDOM)} random cells, AllInOne.onnx, "
             "2000 boxes per cell and side, a tree per cell. Gap = "
             "sound bound minus the best network value found [deg].\n",
             "| --cb-stuck-splits | max side: median gap | mean | max | within 0.05 | "
             "min side: median gap | mean | max | within 0.05 | wall [s] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for rule in RULES:
            wall = _run(f"{tmp}/rule{rule}", rule)
            up, down = _gaps(f"{tmp}/rule{rule}")
            lines.append(f"| {rule} | {_describe(up)} | {_describe(down)} | {wall:.1f} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
