"""`reach gap`: relaxed graphs of a finished run (rows only ever remove unsafe causes)."""
from __future__ import annotations

import json
import sqlite3

import pytest

from reach.engine.reach_step.reachability import ReachOptions
from reach.cli.main import main
from reach.base.options import PipelineOptions
from reach.passes.scaffold import RunRequest
from reach.passes.analysis import run
from reach.report.gap import gap_breakdown

FAST = PipelineOptions(n_sims=12, n_regression=200)


@pytest.fixture
def small_run(tmp_path, tiny_onnx):
    out = str(tmp_path / "run")
    run(RunRequest(str(tiny_onnx), out, None, workers=1, grid_shape=(6, 6), chunk_cells=12),
        FAST, ReachOptions(), progress=False)
    return out


def test_rows_are_ordered_and_complete(small_run):
    gap = gap_breakdown(small_run)
    pct = [r["safe_percent"] for r in gap["rows"]]
    assert None not in pct and len(pct) == 4
    assert pct[0] <= pct[1] <= pct[2]           # each relaxation only removes unsafe causes
    assert gap["rows"][0]["directly_unsafe"] >= gap["rows"][1]["directly_unsafe"]


def test_sampled_successors_drive_the_sampled_row(small_run):
    """Marking every sampled end point as outside the grid must make the sampled graph 0 %."""
    db = sqlite3.connect(f"{small_run}/reach.sqlite")
    rows = db.execute("SELECT k, stats FROM cells").fetchall()
    for k, stats in rows:
        s = json.loads(stats)
        s["sim_leaves_grid"] = True
        db.execute("UPDATE cells SET stats = ? WHERE k = ?", (json.dumps(s), k))
    db.commit()
    db.close()
    assert gap_breakdown(small_run)["rows"][3]["safe_percent"] == 0.0


def test_cli_json_and_incomplete_run(small_run, tmp_path, tiny_onnx, capsys):
    assert main(["gap", small_run, "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)["rows"]) == 4
    part = str(tmp_path / "part")
    run(RunRequest(str(tiny_onnx), part, [0, 1], workers=1, grid_shape=(6, 6)), FAST,
        ReachOptions(), progress=False)
    assert main(["gap", part]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "2 of 36 cells" in err


def test_sampled_successors_from_a_run_with_the_same_simulations(small_run, tmp_path, tiny_onnx):
    from checker.errors import InputError
    from reach.base.options import GammaGrowth

    other = str(tmp_path / "escape")
    run(RunRequest(str(tiny_onnx), other, None, workers=1, grid_shape=(6, 6), chunk_cells=5),
        PipelineOptions(n_sims=12, n_regression=200, gamma_growth=GammaGrowth.ESCAPE),
        ReachOptions(), progress=False)
    own, borrowed = gap_breakdown(small_run), gap_breakdown(small_run, sampled_from=other)
    assert own["rows"][3] == borrowed["rows"][3]          # same simulations, same sampled graph
    seeded = str(tmp_path / "seed1")
    run(RunRequest(str(tiny_onnx), seeded, None, workers=1, grid_shape=(6, 6)),
        PipelineOptions(n_sims=12, n_regression=200, seed=1), ReachOptions(), progress=False)
    with pytest.raises(InputError, match="simulations differ"):
        gap_breakdown(small_run, sampled_from=seeded)
