"""Pipeline: worker count does not change results; a killed run resumes with whole cells only."""
from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from reach.engine.reach_step.reachability import ReachOptions
from reach.base.options import PipelineOptions
from reach.passes.scaffold import RunRequest
from reach.passes.analysis import run
from reach.results.summary import run_summary as summarize
from reach.store.run_store import RunStore

FAST = PipelineOptions(n_sims=12, n_regression=200)


def test_workers_give_identical_cells(tmp_path, tiny_onnx):
    cells = list(range(20, 30))
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    ra = run(RunRequest(str(tiny_onnx), a, cells, workers=1, grid_shape=(8, 8), chunk_cells=4),
             FAST,
             ReachOptions(), progress=False)
    rb = run(RunRequest(str(tiny_onnx), b, cells, workers=2, grid_shape=(8, 8), chunk_cells=3),
             FAST,
             ReachOptions(), progress=False)
    assert ra.computed == rb.computed == 10 and ra.evaluations == rb.evaluations > 0
    with RunStore.open(a) as sa, RunStore.open(b) as sb:
        assert list(sa.cells()) == list(sb.cells())
        assert sa.meta()["options_hash"] == sb.meta()["options_hash"]
    s = summarize(a)
    assert s["cells_done"] == 10 and s["p1"]["safe_cells"] <= 10


@pytest.mark.slow
@pytest.mark.parametrize("executor,side", [([], 12), (["--scheduler", "local:2"], 8)],
                         ids=["pool", "dask"])
def test_killed_run_resumes(tmp_path, tiny_onnx, executor, side):
    """kill -9 of the client mid-run, then the same command: nothing lost, nothing redone."""
    out = tmp_path / "run"
    argv = [sys.executable, "-m", "reach.cli.main", "run", "--network", str(tiny_onnx), "--out",
            str(out), "--grid", f"{side}x{side}", "--n-sims", "12", "--n-regression", "200",
            "--chunk-cells", "2", "--no-progress", *executor]
    n_cells = side * side
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    db = out / "reach.sqlite"
    n = 0
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
        if db.exists():
            try:
                n = sqlite3.connect(db).execute("SELECT COUNT(*) FROM cells").fetchone()[0]
            except sqlite3.DatabaseError:
                continue
            if n >= 6:
                break
    assert proc.poll() is None, "the run finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with RunStore.open(str(out)) as st:
        kept = st.n_cells()
        assert 6 <= kept < n_cells
        assert all(m["status"] in ("ok", "unresolved") for m in st.cells())
    done = subprocess.run(argv, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert f"{n_cells - kept} cells computed, {kept} already stored" in done.stdout
    assert summarize(str(out))["cells_done"] == n_cells
