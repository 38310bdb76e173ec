"""The certify-slice bench and the certify profiler on tiny inputs (no timing asserted)."""
from __future__ import annotations

import math

import pytest

from perf.bench_certify_slice import PAPER_ONNX, reference_workload, section
from perf.profile_certify import StageProfiles, report


@pytest.mark.skipif(not PAPER_ONNX.exists(), reason="needs ../shared/taxinet/AllInOne.onnx")
def test_the_reference_workload_is_fixed():
    a, b = reference_workload(str(PAPER_ONNX), 2), reference_workload(str(PAPER_ONNX), 2)
    assert math.isfinite(a) and a == b
    assert reference_workload(str(PAPER_ONNX), 3) != a        # the repeats are really done


def test_the_section_divides_certify_by_the_reference():
    cert = {"wall": 120.0, "cpu": 200.0,
            "stages": [{"name": "analysis", "seconds": 80.0}, {"name": "bounds", "seconds": 40.0}],
            "summary": {"certified": {"p1": {"safe_percent": 79.3}, "p2": {"converged_step": 12}}}}
    text = section(cert, {"wall": 10.0, "cpu": 8.0}, "32x32", 2, 3.0)
    assert text.startswith("## certify slice")
    assert "**12.0**" in text and "**25.0**" in text
    assert "analysis 80, bounds 40" in text and "79.30 %" in text and "step 12" in text
    assert len(text.splitlines()) <= 3             # BENCHMARKS.md is kept within 250 lines


def test_a_stage_called_inside_another_counts_for_the_outer_one():
    sp = StageProfiles()
    inner = sp.wrap("_inner", lambda: sum(range(1000)))
    outer = sp.wrap("_outer", lambda: inner() + sum(range(1000)))
    assert outer() == 2 * sum(range(1000))
    assert set(sp.profiles) == {"_outer"}
    assert inner() == sum(range(1000))             # called on its own it is its own stage
    assert set(sp.profiles) == {"_outer", "_inner"}
    text = report(sp, total_wall=max(sum(sp.wall.values()), 1e-6), total_cpu=0.0)
    assert "| outer |" in text and "| inner |" in text and "(outside the stages)" in text


def test_a_stopped_profile_reports_the_stages_it_ran(monkeypatch, tmp_path):
    """Ctrl-C (or SIGTERM) inside certify still gives the table of the stages run so far."""
    from perf.profile_certify import profile_certify
    from reach.certify import workflow

    def certify(req, options=None):
        workflow._analysis_stage()
        raise KeyboardInterrupt
    monkeypatch.setattr(workflow, "_analysis_stage", lambda: sum(range(1000)))
    monkeypatch.setattr(workflow, "certify", certify)
    text = profile_certify(str(tmp_path / "cert"), "net.onnx", (4, 4))
    assert "stopped early" in text and "no run store yet" in text
    assert "| analysis_stage |" in text
    assert not hasattr(workflow._analysis_stage, "__wrapped__")   # the wrapper is taken off
