"""`make bench` section of the default network: closed-loop check time and figure, vs the paper's.

Runs ``python -m reach.default_net.closed_loop_check --runs 1000 --json`` as a whole process
(imports included) on the shipped default network and, as the baseline in the same command, on
../shared/taxinet/AllInOne.onnx when present, and reports wall time, the fraction of runs that end
with |p| < 2 m after 30 s, and the median final |p|. The training time is not re-measured here
(minutes): it is read from the shipped ``provenance.json``, which says when it was measured.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"


def _check(path: str) -> tuple[float, dict]:
    """(wall seconds, result JSON) of one closed-loop check process."""
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "reach.default_net.closed_loop_check",
                          "--network", path, "--runs", "1000", "--json"],
                         capture_output=True, text=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 1):
        raise RuntimeError(f"closed_loop_check failed on {path}: {out.stderr.strip()}")
    return wall, json.loads(out.stdout)


def _paper_cell_widths(cells: Path, ours: str, paper: str):
    """(cell key, paper cell, fit-residual width of ours, of the paper's) per paper cell."""
    import numpy as np

    from checker.io.onnx_graph import load_network
    nets = [load_network(ours), load_network(paper)]
    rng = np.random.default_rng(0)
    for key, c in json.loads(cells.read_text()).items():
        g, n = np.array([c["gamma_p_m"], c["gamma_theta_deg"]]), 10000
        s = np.stack([rng.uniform(*g[0], n), rng.uniform(*g[1], n)], axis=1)
        x = np.concatenate([rng.uniform(-0.8, 0.8, (n, 2)), s / [6.36615, 17.247995]], axis=1)
        widths = []
        for net in nets:
            phi = net.evaluate(x)[:, 0]
            a = np.c_[s, np.ones(n)]
            r = phi - a @ np.linalg.lstsq(a, phi, rcond=None)[0]
            widths.append(1.1 * float(r.max() - r.min()))
        yield key, c, widths[0], widths[1]


def run() -> str:
    """Markdown section with one row per network."""
    from reach.default_net import default_network_path, provenance_path
    rows = [("default network (shipped)", default_network_path())]
    if PAPER.is_file():
        rows.append(("paper's AllInOne.onnx (baseline)", str(PAPER)))
    lines = ["## Default network (reach.default_net)", "",
             "Closed-loop check: 1000 random starts p in [-9, 9] m, theta in [-10, 10] deg, fresh "
             "random latents every 0.05 s, 30 s, RK4; whole process incl. imports.", "",
             "| network | wall s | runs with final abs(p) < 2 m | median final abs(p) m |",
             "|---|---|---|---|"]
    for label, path in rows:
        wall, res = _check(path)
        lines.append(f"| {label} | {wall:.1f} | {100 * res['fraction_ok']:.1f} % | "
                     f"{res['final_abs_p_median']:.3f} |")
    cells = PAPER.parent / "paper_cells.json"
    if PAPER.is_file() and cells.is_file():
        lines += ["", "Width of the residual (x1.1) of a least-squares linear fit of phi over the "
                  "paper's gamma boxes (10,000 samples, latents over their box):", "",
                  "| cell | default network | paper's network | paper's own U |", "|---|---|---|---|"]
        for key, c, w_ours, w_paper in _paper_cell_widths(cells, rows[0][1], str(PAPER)):
            lines.append(f"| {key} | {w_ours:.2f} | {w_paper:.2f} | "
                         f"{c['U_deg'][1] - c['U_deg'][0]:.2f} |")
    prov = json.loads(Path(provenance_path()).read_text())
    lines += ["", f"Training (from provenance.json, measured when the file was trained): "
              f"{prov['train_seconds']} s wall for `{prov['training_command']}`.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(run())
