"""`reach` CLI in-process: run / show / summary, resume, and every bad-input path (exit 2)."""
from __future__ import annotations

import json
import sqlite3

import pytest

from reach.cli.main import main
from tests.helpers import assert_one_line_error
from tests.reach.conftest import write_controller

FAST = ["--grid", "8x8", "--n-sims", "12", "--n-regression", "200", "--no-progress"]
KEYS = {"id", "index", "box", "gamma", "slope", "intercept", "U", "bloat", "successors",
        "leaves_grid", "status", "verified_U", "control_bounds"}


def _one_line_error(capsys, needle: str) -> str:
    return assert_one_line_error(capsys.readouterr().err, "reach", needle, fix=False)


def test_run_show_summary_resume(tmp_path, tiny_onnx, capsys):
    run = str(tmp_path / "run")
    assert main(["run", "--network", str(tiny_onnx), "--out", run, "--cells", "cell_3_3,28-30",
                 *FAST]) == 0
    assert "4 cells computed, 0 already stored" in capsys.readouterr().out
    assert main(["show", run, "cell_3_3", "--json"]) == 0
    model = json.loads(capsys.readouterr().out)
    assert set(model) == KEYS and model["id"] == "cell_27" and model["index"] == [3, 3]
    assert model["status"] == "ok" and model["successors"]
    assert main(["show", run, "cell_27"]) == 0
    assert "successors" in capsys.readouterr().out
    assert main(["summary", run, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["cells_done"] == 4 and s["cells_total"] == 64 and not s["p1"]["complete"]
    assert main(["run", "--network", str(tiny_onnx), "--out", run, "--cells", "28-30,cell_3_3",
                 *FAST]) == 0
    assert "0 cells computed, 4 already stored" in capsys.readouterr().out
    # other options -> refused, naming what differs; --recompute -> recomputed
    assert main(["run", "--network", str(tiny_onnx), "--out", run, "--cells", "27", *FAST,
                 "--seed", "5"]) == 2
    err = _one_line_error(capsys, "--seed 0 -> 5")
    assert "4 stored cell(s) stale" in err and "--recompute" in err
    assert main(["run", "--network", str(tiny_onnx), "--out", run, "--cells", "27", *FAST,
                 "--seed", "5", "--recompute"]) == 0
    assert "1 cells computed" in capsys.readouterr().out
    assert main(["summary", run]) == 0
    out = capsys.readouterr().out
    assert "P1:" in out and "P2:" in out and "1/64 cells done" in out


def test_help_teaches(capsys):
    with pytest.raises(SystemExit) as ei:
        main(["run", "--help"])
    assert ei.value.code == 0
    out = capsys.readouterr().out
    for word in ("--network", "--cells", "--workers", "--grid", "--bloat", "cell_<i>_<j>",
                 "resume"):
        assert word in out


def test_missing_network(tmp_path, capsys):
    assert main(["run", "--network", str(tmp_path / "nope.onnx"), "--out", str(tmp_path / "r"),
                 *FAST]) == 2
    _one_line_error(capsys, "nope.onnx")


def test_not_onnx(tmp_path, capsys):
    bad = tmp_path / "bad.onnx"
    bad.write_text("definitely not a protobuf\n" * 20)
    assert main(["run", "--network", str(bad), "--out", str(tmp_path / "r"), *FAST]) == 2
    _one_line_error(capsys, "bad.onnx")


@pytest.mark.parametrize("n_in,n_out", [(3, 1), (4, 2)])
def test_wrong_shape_network(tmp_path, capsys, n_in, n_out):
    path = write_controller(tmp_path / "shape.onnx", n_in, n_out)
    assert main(["run", "--network", str(path), "--out", str(tmp_path / "r"), *FAST]) == 2
    err = _one_line_error(capsys, "shape.onnx")
    assert "needs 4 inputs and 1 output" in err


def test_unknown_cell_ids(tmp_path, tiny_onnx, capsys):
    assert main(["run", "--network", str(tiny_onnx), "--out", str(tmp_path / "r"),
                 "--cells", "cell_99", *FAST]) == 2
    _one_line_error(capsys, "outside the grid")
    assert main(["run", "--network", str(tiny_onnx), "--out", str(tmp_path / "r"),
                 "--cells", "banana", *FAST]) == 2
    _one_line_error(capsys, "unknown cell id")
    run = str(tmp_path / "r2")
    assert main(["run", "--network", str(tiny_onnx), "--out", run, "--cells", "0", *FAST]) == 0
    capsys.readouterr()
    assert main(["show", run, "cell_5"]) == 2
    _one_line_error(capsys, "cell_5 has not been computed")
    assert main(["show", run, "cell_8_0"]) == 2
    _one_line_error(capsys, "outside the grid")


def test_corrupt_store(tmp_path, tiny_onnx, capsys):
    run = tmp_path / "r"
    run.mkdir()
    (run / "reach.sqlite").write_bytes(b"\x00garbage" * 500)
    for argv in (["summary", str(run)], ["show", str(run), "cell_0"],
                 ["run", "--network", str(tiny_onnx), "--out", str(run), *FAST]):
        assert main(argv) == 2
        _one_line_error(capsys, "reach.sqlite")
    conn = sqlite3.connect(tmp_path / "foreign.sqlite")
    conn.execute("CREATE TABLE x (y)")
    conn.close()
    other = tmp_path / "other"
    other.mkdir()
    (tmp_path / "foreign.sqlite").rename(other / "reach.sqlite")
    assert main(["summary", str(other)]) == 2
    _one_line_error(capsys, "not a reach store")


def test_missing_run_folder(tmp_path, capsys):
    assert main(["summary", str(tmp_path / "none")]) == 2
    _one_line_error(capsys, "no reach store here")


def test_other_grid_in_same_folder(tmp_path, tiny_onnx, capsys):
    run = str(tmp_path / "r")
    assert main(["run", "--network", str(tiny_onnx), "--out", run, "--cells", "0", *FAST]) == 0
    capsys.readouterr()
    argv = ["run", "--network", str(tiny_onnx), "--out", run, "--cells", "0", *FAST]
    argv[argv.index("8x8")] = "4x4"
    assert main(argv) == 2
    _one_line_error(capsys, "use another --out folder")


def test_no_default_network(tmp_path, monkeypatch, capsys):
    import reach.default_net as dn

    monkeypatch.setattr(dn, "default_network_path", lambda: str(tmp_path / "absent.onnx"))
    assert main(["run", "--out", str(tmp_path / "r"), *FAST]) == 2
    _one_line_error(capsys, "--network ../shared/taxinet/AllInOne.onnx")


def test_bad_option_value(tmp_path, tiny_onnx, capsys):
    assert main(["run", "--network", str(tiny_onnx), "--out", str(tmp_path / "r"), *FAST,
                 "--bloat-growth", "0.5"]) == 2
    _one_line_error(capsys, "PipelineOptions.bloat_growth must be > 1")
    assert main(["run", "--network", str(tiny_onnx), "--out", str(tmp_path / "r"), *FAST,
                 "--workers", "0"]) == 2
    _one_line_error(capsys, "--workers")
    # a yes/no flag takes true/false (yes/no, 1/0); a typo is an error, not a silent "false"
    with pytest.raises(SystemExit) as exc:
        main(["run", "--network", str(tiny_onnx), "--out", str(tmp_path / "r"), *FAST,
              "--reach-successors-from-set", "ture"])
    assert exc.value.code == 2 and "expected true or false" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
