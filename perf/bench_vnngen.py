"""`make bench` section of vnngen: export all 16384 TaxiNet cells in skip form, time and size.

Targets: ``vnngen export --cells all`` (skip form) <= 60 s and <= 100 MB on disk.
Measured as a whole process (``python -m vnngen.cli export ...``, imports included), then
``vnngen check`` of the result (every property parsed by checker's VNN-LIB reader). Models: a
full reach run's models when ``NNCS_BENCH_RUN`` names one, else a synthetic models JSON for all
16384 cells (random slopes/U on the real grid boxes and γ = cell ± 0.2 width): the export does
the same work for any numbers, and the section says which was used. Network: the shipped default
network if present, else ../shared/taxinet/AllInOne.onnx.
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _network() -> tuple[str, str]:
    """(path, label) of the network to export for."""
    try:
        from reach.default_net import default_network_path
        p = default_network_path()
        if os.path.isfile(p):
            return p, "shipped default network"
    except ImportError:
        pass
    p = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"
    if p.is_file():
        return str(p), "the paper's AllInOne.onnx (no default network in this build)"
    raise RuntimeError("no network: neither the default network nor ../shared exist")


def _synthetic_models(path: Path) -> None:
    """Write interface-#1 models for every cell of the 128x128 grid (random numbers)."""
    import numpy as np

    from reach.base.cells import cell_name
    from reach.systems import taxinet
    grid = taxinet().grid
    rng = np.random.default_rng(0)
    rows = []
    for k in range(grid.n_cells):
        box = grid.box(k)
        w = box[:, 1] - box[:, 0]
        rows.append({"id": cell_name(k), "index": list(grid.index_of(k)), "box": box.tolist(),
                     "gamma": np.stack([box[:, 0] - 0.2 * w, box[:, 1] + 0.2 * w], 1).tolist(),
                     "slope": rng.normal(0, 1, 2).tolist(), "intercept": float(rng.normal(0, 5)),
                     "U": [-float(rng.uniform(0.5, 2)), float(rng.uniform(0.5, 2))]})
    path.write_text(json.dumps(rows))


def _sizes(folder: Path) -> tuple[int, int, int]:
    """(apparent bytes, bytes in allocated blocks, number of files)."""
    app = blocks = n = 0
    for d, _, files in os.walk(folder):
        for f in files:
            st = os.stat(os.path.join(d, f))
            app, blocks, n = app + st.st_size, blocks + st.st_blocks * 512, n + 1
    return app, blocks, n


def _timed(cmd: list[str]) -> tuple[float, str]:
    """Wall seconds and stdout of a child process (raises on failure)."""
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=str(ROOT))
    if r.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed: {r.stderr.strip()}")
    return time.perf_counter() - t0, r.stdout.strip()


def run() -> str:
    """Markdown section with wall time, size on disk and peak memory of the full export."""
    net, net_label = _network()
    with tempfile.TemporaryDirectory(prefix="bench_vnngen_") as tmp:
        tmp_p = Path(tmp)
        run_dir = os.environ.get("NNCS_BENCH_RUN")
        if run_dir:
            source, label = ["--run", run_dir], f"reach run `{run_dir}`"
        else:
            _synthetic_models(tmp_p / "models.json")
            source, label = (["--models", str(tmp_p / "models.json")],
                             "synthetic models JSON for all 16384 cells (no full reach run used)")
        rows = []
        for gz in (False, True):
            out = tmp_p / ("bench_gz" if gz else "bench")
            cmd = [sys.executable, "-m", "vnngen.cli", "export", *source, "--cells", "all",
                   "--form", "skip", "--network", net, "--out", str(out), "--no-progress",
                   "--json"] + (["--gzip"] if gz else [])
            secs, text = _timed(cmd)
            summary = json.loads(text.splitlines()[-1])
            app, blocks, nfiles = _sizes(out)
            check_s, check_out = _timed([sys.executable, "-m", "vnngen.cli", "check", str(out)])
            rows.append((gz, secs, summary, app, blocks, nfiles, check_s, check_out))
        peak_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    lines = ["## vnngen: all 16384 cells in skip form", "",
             f"Network: {net_label}. Models: {label}. Whole processes on this machine "
             "(shared with other work: timings are noisy). Targets: <= 60 s, <= 100 MB.", "",
             "| variant | export wall s | instances | networks | apparent MB | on disk MB "
             "(blocks) | files | `vnngen check` s |",
             "|---|---|---|---|---|---|---|---|"]
    for gz, secs, s, app, blocks, nfiles, check_s, _ in rows:
        lines.append(f"| {'--gzip' if gz else 'plain'} | {secs:.1f} | {s['n_instances']} | "
                     f"{s['n_networks']} | {app / 1e6:.1f} | {blocks / 1e6:.1f} | {nfiles} | "
                     f"{check_s:.1f} |")
    lines += ["", f"Peak RSS of the largest child process: {peak_mb:.0f} MB. "
              f"instances.csv (seed 0): {rows[0][2]['n_selected']} instances, "
              f"{rows[0][2]['selected_timeout_s']:g} s of timeouts (<= 6 h).",
              f"Check output: `{rows[0][7].splitlines()[-1]}`"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
