"""`reach run --hz`, `reach table`, `reach plot`, `reach report`, `reach bounds-check` in-process."""
from __future__ import annotations

import json

import pytest

from reach.cli.main import main
from tests.reach.baseline_helpers import write_random_mlp
from tests.reach.report.conftest import make_store


def test_run_hz_then_table_show_and_bounds_check(tmp_path, capsys):
    net = write_random_mlp(tmp_path / "rand.onnx", seed=4)
    out = str(tmp_path / "hz2")
    rc = main(["run", "--network", str(net), "--out", out, "--grid", "6x6", "--hz", "2",
               "--control-bounds", "sound", "--no-progress"])
    assert rc == 0 and "2 Hz, sound control bounds: 36 cells computed" in capsys.readouterr().out
    assert main(["show", out, "cell_7", "--json"]) == 0
    model = json.loads(capsys.readouterr().out)
    lo, hi = model["control_bounds"]
    assert lo < hi and model["slope"] == [0.0, 0.0]
    assert main(["table", out, "--json"]) == 0
    row = json.loads(capsys.readouterr().out)[0]
    assert row["hz"] == 2 and row["paper_p1_percent"] == 89 and row["p2_steps"] == 60
    assert row["control_bounds"] == ("sound (tol 0.05 deg, 500 boxes, stuck 2, blocks 2x2, "
                                      "line split, alpha 50x10)")
    assert main(["bounds-check", out, "--points", "100000", "--json"]) == 0
    chk = json.loads(capsys.readouterr().out)
    assert chk["points"] == 100000 and chk["violations"] == 0 and chk["mode"] == "sound"
    assert main(["table", out]) == 0
    assert "2 Hz" in capsys.readouterr().out


def test_plot_and_report(tmp_path, capsys, fixed_run):
    assert main(["plot", fixed_run, "--out", str(tmp_path / "f"), "--cell", "cell_3_4"]) == 0
    printed = capsys.readouterr().out.split()
    assert any(p.endswith("cell_28.png") for p in printed) and len(printed) == 4
    assert main(["report", fixed_run, "--out", str(tmp_path / "r")]) == 0
    assert capsys.readouterr().out.strip().endswith("report.html")


@pytest.mark.parametrize("argv, msg", [
    (["run", "--hz", "0", "--network", "x.onnx"], "bad frequency"),
    (["run", "--hz", "abc", "--network", "x.onnx"], "--hz"),
    (["table", "/nonexistent/run"], "no reach store here"),
    (["plot", "/nonexistent/run", "--out", "o"], "no reach store here"),
])
def test_bad_input_is_one_line_exit_2(argv, msg, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "Traceback" not in err


def test_bounds_check_needs_control_bounds(tmp_path, capsys):
    run = make_store(tmp_path / "inf", {k: [k] for k in range(9)}, set())
    assert main(["bounds-check", run]) == 2
    assert "no cell of this run has control bounds" in capsys.readouterr().err


def test_bounds_compare_ranks_budgets_and_flags_a_disjoint_cell(tmp_path, capsys):
    """Root-box bounds (1 box) against a real budget on the same cells: the budgeted run is
    tighter everywhere it differs and converges more; an unsound (shifted) interval is found
    as disjoint and makes the command exit 1."""
    from reach.store.run_store import RunStore

    net = write_random_mlp(tmp_path / "rand.onnx", seed=4)
    runs = {}
    for name, boxes in (("root", "1"), ("bab", "300")):
        runs[name] = str(tmp_path / name)
        assert main(["run", "--network", str(net), "--out", runs[name], "--grid", "4x4",
                     "--hz", "1", "--cb-max-boxes", boxes, "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["bounds-compare", runs["root"], runs["bab"], "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["cells"] == 16 and res["disjoint"] == 0 and res["both_sound"]
    assert res["a_tighter"] == 0 and res["b_tighter"] > 0
    assert res["b"]["mean_width_deg"] < res["a"]["mean_width_deg"]
    assert res["b"]["converged_fraction"] >= res["a"]["converged_fraction"]
    assert res["a"]["mean_seconds_per_cell"] > 0
    with RunStore.open(runs["bab"]) as st:
        lo, hi = st.cell(5)["control_bounds"]
        st.update_cell(5, control_bounds=[hi + 100.0, hi + 101.0])     # not sound
    assert main(["bounds-compare", runs["root"], runs["bab"]]) == 1
    assert "disjoint: 1 (cell_5)" in capsys.readouterr().out
