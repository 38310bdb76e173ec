"""`make run`'s main job runs end to end on the embedded default network (tiny grid)."""
from __future__ import annotations

import json

import pytest

from nncs.main_job import main


@pytest.mark.slow
def test_main_job_end_to_end(tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["--out", str(run), "--grid", "2x2", "--workers", "1", "--check", "1",
                 "--timeout", "5"]) == 0
    out = capsys.readouterr().out
    for step in ("1/5", "2/5", "3/5", "4/5", "5/5"):
        assert f"== {step}" in out and f"-- {step}" in out
    assert (run / "reach.sqlite").exists()
    assert (run / "benchmark" / "instances.csv").exists()
    assert (run / "benchmark" / "sample.csv").read_text().count("\n") == 1
    assert (run / "report" / "report.html").stat().st_size > 10_000
    from reach.store.run_store import RunStore
    models = list(RunStore.open(str(run)).cells())
    assert len(models) == 4
    assert all(m.get("verified_status") for m in models)    # certify reached every cell
    assert "P1 certified:" in out
    json.dumps(models)   # the store round-trips to JSON
    # a second run of the job (make run twice, or a resume after step 3) computes nothing new
    # and ends the same way
    sample = (run / "benchmark" / "sample.csv").read_text()
    assert main(["--out", str(run), "--grid", "2x2", "--workers", "1", "--check", "1",
                 "--timeout", "5"]) == 0
    again = capsys.readouterr().out
    assert "-- 5/5" in again and "0 computed" in again
    assert (run / "benchmark" / "sample.csv").read_text() == sample
    assert list(RunStore.open(str(run)).cells()) == models
