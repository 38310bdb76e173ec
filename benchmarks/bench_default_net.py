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
    prov = json.loads(Path(provenance_path()).read_text())
    lines += ["", f"Training (from provenance.json, measured when the file was trained): "
              f"{prov['train_seconds']} s wall for `{prov['training_command']}`.", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    print(run())
