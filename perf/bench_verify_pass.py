"""Benchmark of the verified-U pass (`reach verify`) on a fixed sample of the default network.

Computes a fixed slice of the 128 x 128 grid with `reach run` into a temp folder (not timed),
then times `reach verify` on it with a fixed per-query timeout, and reports per-cell time, the
share of cells whose sampled U was broken, how much U grew, the share left undecided, and an
extrapolation to the full grid (per-cell mean x 16384 / workers). Environment knobs:
``BENCH_VERIFY_CELLS`` (cell SPEC, default 8 cells around the centre), ``BENCH_VERIFY_TIMEOUT``
(seconds per query, default 60), ``BENCH_VERIFY_NETWORK`` (ONNX, default the shipped network).
"""
from __future__ import annotations

import os
import tempfile
import time

__all__ = ["run"]

_CELLS = "8000,8128,8256,8257,8384,8512,4000,12000"


def run() -> str:
    """Markdown section with the measured figures."""
    from checker.options import VerifyOptions
    from reach.engine.reach_step.reachability import ReachOptions
    from reach.default_net import default_network_path
    from reach.base.options import PipelineOptions
    from reach.passes.scaffold import RunRequest
    from reach.systems.registry import build_system
    from reach.passes.analysis import run as reach_run
    from reach.store.run_store import RunStore
    from reach.systems.grid import parse_cell_spec
    from reach.passes.verify import verify_run

    net = os.environ.get("BENCH_VERIFY_NETWORK") or default_network_path()
    timeout = float(os.environ.get("BENCH_VERIFY_TIMEOUT", "60"))
    system = build_system("taxinet", (128, 128))
    cells = parse_cell_spec(os.environ.get("BENCH_VERIFY_CELLS", _CELLS), system.grid)
    with tempfile.TemporaryDirectory() as d:
        req = RunRequest(network_path=net, run_dir=d, cells=cells)
        reach_run(req, PipelineOptions(), ReachOptions(), progress=False)
        t0 = time.perf_counter()
        rep = verify_run(d, cells, VerifyOptions(timeout_s=timeout), progress=False)
        wall = time.perf_counter() - t0
        with RunStore.open(d) as st:
            models = [st.cell(k) for k in cells]
    growth = []
    for m in models:
        if m.get("verified_grew") and m.get("verified_U"):
            w0, w1 = m["U"][1] - m["U"][0], m["verified_U"][1] - m["verified_U"][0]
            growth.append(w1 / w0)
    per_cell = wall / max(1, len(cells))
    cpu = sum(float(m.get("verified_cpu_seconds", 0.0)) for m in models) / max(1, len(cells))
    n = len(cells)
    rows = [f"| cells | {n} ({os.path.basename(net)}, 128x128, timeout {timeout:g} s/query) |",
            f"| wall time | {wall:.1f} s ({per_cell:.1f} s per cell; CPU {cpu:.1f} s per cell) |",
            f"| outcomes | " + ", ".join(f"{v} {k}" for k, v in rep.counts.items()) + " |",
            f"| sampled U broken (confirmed counterexample) | {rep.broken}/{n} |",
            f"| U grew (counterexample or widening after a timeout) | {rep.grew}/{n} |",
            "| U width growth (verified / sampled) | " +
            (", ".join(f"x{g:.2f}" for g in growth) or "none verified after growing") + " |",
            f"| undecided at this timeout | {rep.counts.get('undecided', 0)}/{n} |",
            f"| extrapolated full grid (16384 cells) | {per_cell * 16384 / 3600:.1f} h on 1 "
            f"worker, {per_cell * 16384 / 7200:.1f} h on 2 (from CPU time on idle cores: "
            f"{cpu * 16384 / 7200:.1f} h on 2) |"]
    return ("## Verified U pass (`reach verify`)\n\n"
            "Noisy: measured on a shared 2-core machine.\n\n| what | value |\n|---|---|\n"
            + "\n".join(rows) + "\n")


if __name__ == "__main__":
    print(run())
