"""``vnngen`` CLI in-process: exit codes, one-line errors, no half-written folder."""
from __future__ import annotations

import json
import os

import pytest

from tests.helpers import assert_one_line_error
from tests.vnngen.conftest import make_mlp, synthetic_models
from vnngen.cli import main


def _export(tmp_path, models, net, *extra):
    return main(["export", "--models", str(models), "--network", str(net),
                 "--out", str(tmp_path / "out"), "--no-progress", *extra])


def _one_line_error(capsys, *needles):
    return assert_one_line_error(capsys.readouterr().err, "vnngen", *needles, fix=False)


def test_export_then_check(tmp_path, models_file, tiny_net, capsys):
    assert _export(tmp_path, models_file, tiny_net, "--cells", "cell_0,cell_1290,8000-8001",
                   "--json") == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["n_instances"] == 4 and summary["form"] == "skip"
    assert main(["check", str(tmp_path / "out")]) == 0
    assert "valid: 4 instances" in capsys.readouterr().out


def test_missing_field(tmp_path, tiny_net, capsys):
    entries = synthetic_models([1, 2])
    del entries[1]["U"]
    p = tmp_path / "m.json"
    p.write_text(json.dumps(entries))
    assert _export(tmp_path, p, tiny_net) == 2
    _one_line_error(capsys, "m.json:[1]", "missing field(s) U", "fix:")
    assert not (tmp_path / "out").exists()


def test_cell_outside_grid(tmp_path, models_file, tiny_net, capsys):
    assert _export(tmp_path, models_file, tiny_net, "--cells", "cell_16384") == 2
    _one_line_error(capsys, "outside the grid")
    assert _export(tmp_path, models_file, tiny_net, "--cells", "cell_2") == 2
    _one_line_error(capsys, "no model for cell_2")
    bad = synthetic_models([3])
    bad[0]["id"] = "cell_128_0"
    p = tmp_path / "b.json"
    p.write_text(json.dumps(bad))
    assert _export(tmp_path, p, tiny_net) == 2
    _one_line_error(capsys, "b.json", "outside the grid")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("form", ["skip", "percell", "io"])
def test_onnx_the_edit_cannot_handle(tmp_path, models_file, capsys, form):
    net = make_mlp(tmp_path / "two.onnx", extra_output=True)
    assert _export(tmp_path, models_file, net, "--form", form) == 2
    _one_line_error(capsys, "two.onnx", "2 outputs")
    assert not (tmp_path / "out").exists()
    assert [p for p in os.listdir(tmp_path) if p.startswith(".out")] == []


def test_other_bad_input(tmp_path, models_file, tiny_net, capsys):
    assert _export(tmp_path, models_file, tmp_path / "none.onnx") == 2
    _one_line_error(capsys, "none.onnx", "network file not found")
    assert _export(tmp_path, models_file, tiny_net, "--timeout", "-1") == 2
    _one_line_error(capsys, "--timeout")
    (tmp_path / "out").mkdir()
    assert _export(tmp_path, models_file, tiny_net) == 2
    _one_line_error(capsys, "output folder exists", "--force")
    assert _export(tmp_path, models_file, tiny_net, "--force") == 2     # not an export
    _one_line_error(capsys, "out", "has no .vnngen-export.json", "fix:")
    (tmp_path / "out").rmdir()
    assert _export(tmp_path, models_file, tiny_net) == 0
    assert _export(tmp_path, models_file, tiny_net, "--force") == 0
    assert main(["check", str(tmp_path / "nope")]) == 2
    _one_line_error(capsys, "not a folder")
    assert main(["export", "--run", str(tmp_path / "norun"), "--out", str(tmp_path / "o2"),
                 "--network", str(tiny_net)]) == 2
    _one_line_error(capsys, "norun")


def test_check_invalid_folder_exit_1(tmp_path, capsys):
    (tmp_path / "d").mkdir()
    assert main(["check", str(tmp_path / "d")]) == 1
    assert "instances.csv: missing" in capsys.readouterr().out


@pytest.mark.parametrize("kind", ["file_link", "folder_link", "dotdot", "absolute"])
def test_check_refuses_paths_leaving_the_folder(tmp_path, capsys, kind):
    """A listed path outside the folder (a link included) is a problem and is never read."""
    from tests.checker.frontend_nets import write_net, write_prop
    bench, outside = tmp_path / "bench", tmp_path / "outside"
    bench.mkdir()
    outside.mkdir()
    write_prop(outside / "p.vnnlib", "sat")
    write_net(bench / "n.onnx")
    rel = {"file_link": "p.vnnlib", "folder_link": "props/p.vnnlib",
           "dotdot": "../outside/p.vnnlib", "absolute": str(outside / "p.vnnlib")}[kind]
    if kind == "file_link":
        (bench / "p.vnnlib").symlink_to(outside / "p.vnnlib")
    elif kind == "folder_link":
        (bench / "props").symlink_to(outside, target_is_directory=True)
    (bench / "instances.csv").write_text(f"n.onnx,{rel},60\n")
    assert main(["check", str(bench)]) == 1
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if "leaves the benchmark folder" in ln)
    assert line.startswith(f"{bench / 'instances.csv'}:1: property ") and "(fix: " in line
    assert "0 properties parsed" in out


def test_check_reports_a_binary_csv(tmp_path, capsys):
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "instances.csv").write_bytes(bytes(range(256)) * 8)
    assert main(["check", str(tmp_path / "d")]) == 1
    out, err = capsys.readouterr()
    assert "instances.csv: not a text CSV file" in out and err == ""


def test_help_teaches(capsys):
    with pytest.raises(SystemExit) as e:
        main(["export", "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    for word in ("skip", "percell", "io", "paper_cells.json", "examples:", "--gzip", "--domain"):
        assert word in out
