"""The comparison table: P1/P2 recomputed from the stored graph, paper numbers, frequencies."""
from __future__ import annotations

import math

import pytest

from reach.report.run_views import load_run, load_views
from reach.report.table import (PAPER_P1, format_table, missing_paper_columns, p2_sets, paper_key,
                                run_row, sort_rows)
from tests.reach.report.conftest import make_store

# 3x3 grid: 0 -> 1 -> 2 (2 leaves the grid); 3..8 loop on themselves; so 0, 1, 2 unsafe
EDGES = {0: [1], 1: [2], 2: [2], **{k: [k] for k in range(3, 9)}}


def test_p1_p2_and_paper_numbers_of_an_inf_run(tmp_path):
    row = run_row(load_run(make_store(tmp_path / "inf", EDGES, {2})))
    assert math.isinf(row.hz) and row.label == "∞ Hz (γ uniform) sampled U, unsound" and not row.verified_u
    assert row.p1_safe_cells == 6 and row.p1_safe_percent == pytest.approx(600 / 9)
    assert row.paper_p1_percent == 84 and row.gap_points == pytest.approx(600 / 9 - 84)
    assert row.p2_steps == 30 and row.control_bounds == "-"
    assert row.wall_seconds == pytest.approx(18.0) and row.wall_kind == "sum of cell seconds"


def test_fixed_frequency_run_uses_30_f_steps_and_its_wall_time(tmp_path):
    run = make_store(tmp_path / "f", EDGES, {2}, meta={"hz": 10.0, "wall_seconds": 5.0,
                                                       "control_bounds_mode": "sampled"})
    row = run_row(load_run(run))
    assert row.hz == 10 and row.label == "10 Hz" and row.paper_p1_percent == 76
    assert row.p2_steps == 300 and row.control_bounds == "sampled (unsound)"
    assert row.wall_seconds == 5.0 and row.wall_kind == "wall"
    # P2 from p in [-9, 9], θ in [-10, 10]: on 3x3 the middle θ row (cells 1, 4, 7) and its
    # neighbours by touching; 1 -> 2 -> 2 and the others loop: fixpoint after one step
    sets = p2_sets(load_run(run))
    assert len(sets) >= 1 and sets[-1].sum() == row.p2_cells


def test_verified_run_and_unknown_frequency(tmp_path):
    views = load_views(make_store(tmp_path / "v", EDGES, {2}, verified=True))
    assert [w.verified for w in views] == [False, True]
    v = run_row(views[1])
    assert v.verified_u and v.label == "∞ Hz, verified U (γ uniform) [U: checker]" and v.paper_p1_percent == 83
    # cell 4 has no verified fields: unsafe in the verified graph (only), nothing reaches it
    assert v.p1_safe_cells == 5 and run_row(views[0]).p1_safe_cells == 6
    assert v.cells_done == 8
    odd = run_row(load_run(make_store(tmp_path / "o", EDGES, {2}, meta={"hz": 3.0})))
    assert odd.paper_p1_percent is None and odd.gap_points is None and odd.label == "3 Hz"
    rows = sort_rows([v, odd])
    assert [r.label for r in rows] == ["3 Hz", "∞ Hz, verified U (γ uniform) [U: checker]"]
    assert "1 Hz" in missing_paper_columns(rows) and "∞ Hz" in missing_paper_columns(rows)
    text = format_table(rows)
    assert text.count("\n") == 3 and "| 3 Hz |" in text
    assert paper_key(1.0, False) == "1" and paper_key(math.inf, True) == "inf-verified"
    assert [v for _, _, v in PAPER_P1] == [90, 89, 76, 0, 84, 83]


def test_missing_cells_count_as_unsafe(tmp_path):
    row = run_row(load_run(make_store(tmp_path / "m", {k: [k] for k in range(3, 9)}, set())))
    assert row.cells_done == 6 and row.p1_safe_cells == 6


def test_real_fixed_run_row(fixed_run):
    row = run_row(load_run(fixed_run))
    assert row.cells_done == row.cells_total == 64 and row.hz == 10
    assert 0 <= row.p1_safe_percent <= 100 and row.wall_kind == "wall"
    assert row.to_json()["hz"] == 10
