"""`vnngen export --force` replaces only an unchanged earlier export (its marker lists every
file); any other folder, file or link is refused with the reason and left as it was."""
from __future__ import annotations

import json
import os

import pytest

from vnngen.cli import main
from vnngen.export_marker import MARKER


def _export(tmp_path, models, net, out, *extra):
    return main(["export", "--models", str(models), "--network", str(net), "--out", str(out),
                 "--no-progress", "--cells", "cell_0,cell_1", *extra])


def _err(capsys):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("vnngen: error: "), err
    assert "Traceback" not in err and "(fix: " in err
    return err


def _tree(path):
    return sorted(os.path.relpath(os.path.join(r, f), path)
                  for r, _, fs in os.walk(path) for f in fs)


def test_force_replaces_an_earlier_export(tmp_path, models_file, tiny_net, capsys):
    out = tmp_path / "bench"
    assert _export(tmp_path, models_file, tiny_net, out) == 0
    marker = json.loads((out / MARKER).read_text())
    assert marker["files"] == [p for p in _tree(out) if p != MARKER]
    assert _export(tmp_path, models_file, tiny_net, out, "--force", "--seed", "3") == 0
    assert "seed 3" in (out / "README.md").read_text()


@pytest.mark.parametrize("form", ["skip", "percell", "io", "portable"])
def test_force_twice_on_the_same_folder_in_every_form(tmp_path, models_file, tiny_net, form,
                                                      capsys):
    # every file a form writes (the portable chains too) is in the marker, so --force keeps
    # working on its own output
    out = tmp_path / "bench"
    for extra in ([], ["--force"], ["--force", "--seed", "3"]):
        assert _export(tmp_path, models_file, tiny_net, out, "--form", form, *extra) == 0, \
            capsys.readouterr().err
        marker = json.loads((out / MARKER).read_text())
        assert marker["files"] == [p for p in _tree(out) if p != MARKER]


@pytest.mark.parametrize("where", ["top", "onnx", "vnnlib"])
def test_force_refuses_an_export_with_a_file_added(tmp_path, models_file, tiny_net, capsys,
                                                   where):
    out = tmp_path / "bench"
    assert _export(tmp_path, models_file, tiny_net, out) == 0
    capsys.readouterr()
    added = (out if where == "top" else out / where) / "my_notes.txt"
    added.write_text("mine")
    before = _tree(out)
    assert _export(tmp_path, models_file, tiny_net, out, "--force") == 2
    err = _err(capsys)
    assert "my_notes.txt" in err and "did not write" in err and str(out) in err
    assert _tree(out) == before and added.read_text() == "mine"


def test_force_refuses_a_folder_without_marker(tmp_path, models_file, tiny_net, capsys):
    out = tmp_path / "photos"
    out.mkdir()
    (out / "holiday.jpg").write_bytes(b"\xff\xd8")
    assert _export(tmp_path, models_file, tiny_net, out, "--force") == 2
    assert "has no .vnngen-export.json" in _err(capsys)
    assert os.listdir(out) == ["holiday.jpg"]


def test_force_refuses_a_file_a_link_and_a_foreign_marker(tmp_path, models_file, tiny_net,
                                                         capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    assert _export(tmp_path, models_file, tiny_net, f, "--force") == 2
    assert "not a folder" in _err(capsys) and f.read_text() == "x"
    real = tmp_path / "real"
    assert _export(tmp_path, models_file, tiny_net, real) == 0
    link = tmp_path / "link"
    link.symlink_to(real)
    assert _export(tmp_path, models_file, tiny_net, link, "--force") == 2
    assert "not a folder" in _err(capsys) and (real / MARKER).exists()
    (real / MARKER).write_text('{"format": "something else", "files": []}')
    assert _export(tmp_path, models_file, tiny_net, real, "--force") == 2
    assert "not an export marker" in _err(capsys)
    (real / MARKER).write_text("\x00 not json")
    assert _export(tmp_path, models_file, tiny_net, real, "--force") == 2
    assert "unreadable export marker" in _err(capsys)
    assert (real / "instances.csv").exists()
