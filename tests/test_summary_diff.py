"""`python -m nncs.summary_diff`: equal summaries pass, any changed result field is named."""
from __future__ import annotations

import json

from nncs.summary_diff import differences, main


def _summary() -> dict:
    return {"run": "runs/a", "cell_seconds": 12.5, "cells_done": 4,
            "p1": {"safe_cells": 3, "safe_percent": 75.0},
            "p2": {"cells_per_step": [4, 3, 3]}}


def test_equal_but_for_the_ignored_fields(tmp_path, capsys):
    a, b = _summary(), {**_summary(), "run": "runs/b", "cell_seconds": 99.0}
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    assert differences(a, b) == []
    assert main([str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 0
    assert "summaries identical" in capsys.readouterr().out


def test_a_changed_field_is_named(tmp_path, capsys):
    a, b = _summary(), _summary()
    b["p2"]["cells_per_step"][2] = 2
    b["p1"]["safe_percent"] = 75.0000001
    del b["cells_done"]
    assert differences(a, b) == ["cells_done: only in A", "p1.safe_percent: 75.0 != 75.0000001",
                                 "p2.cells_per_step[2]: 3 != 2"]
    (tmp_path / "a.json").write_text(json.dumps(a))
    (tmp_path / "b.json").write_text(json.dumps(b))
    assert main([str(tmp_path / "a.json"), str(tmp_path / "b.json")]) == 1
    assert "3 fields differ" in capsys.readouterr().out


def test_int_and_float_are_not_equal():
    # a count turned into a float is a change of the output, even if the value is the same
    assert differences({"n": 1}, {"n": 1.0}) == ["n: 1 != 1.0"]


def test_a_missing_summary_is_one_line_and_exit_2(tmp_path, capsys):
    (tmp_path / "a.json").write_text(json.dumps(_summary()))
    missing = tmp_path / "nope.summary.json"
    assert main([str(tmp_path / "a.json"), str(missing)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(missing) in err and "reach summary" in err
