"""`reach plot|report --out`: a file refused in one line; a failure half-way (disk full) leaves
the output folder as it was (no empty folder, no half-written figure, no temp folder)."""
from __future__ import annotations

import errno
import os

import matplotlib.figure
import pytest

from reach.cli.main import main
from tests.helpers import assert_one_line_error


def _one_line(capsys, *needles):
    return assert_one_line_error(capsys.readouterr().err, "reach", *needles)


@pytest.mark.parametrize("cmd", ["plot", "report"])
def test_out_naming_a_file_is_refused(tmp_path, capsys, fixed_run, cmd):
    f = tmp_path / "taken.txt"
    f.write_text("mine")
    assert main([cmd, fixed_run, "--out", str(f)]) == 2
    _one_line(capsys, "taken.txt", "is a file, not a folder")
    assert f.read_text() == "mine"
    assert main([cmd, fixed_run, "--out", str(tmp_path / "no" / "such" / "dir")]) == 2
    _one_line(capsys, "parent folder does not exist")


def _disk_full_after(monkeypatch, n_ok: int) -> None:
    """Figure.savefig writes n_ok figures, then fails as a full disk does (part of a file)."""
    real = matplotlib.figure.Figure.savefig
    calls = {"n": 0}

    def savefig(self, fname, *a, **kw):
        calls["n"] += 1
        if calls["n"] > n_ok:
            with open(fname, "wb") as fh:
                fh.write(b"\x89PNG half")
            raise OSError(errno.ENOSPC, "No space left on device", str(fname))
        return real(self, fname, *a, **kw)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", savefig)


@pytest.mark.parametrize("cmd", ["plot", "report"])
def test_disk_full_leaves_nothing_new(tmp_path, capsys, monkeypatch, fixed_run, cmd):
    _disk_full_after(monkeypatch, 2)
    out = tmp_path / "out"
    assert main([cmd, fixed_run, "--out", str(out)]) == 2
    _one_line(capsys, "No space left on device", "free disk space")
    assert os.listdir(tmp_path) == []                   # no empty folder, no temp folder


def test_disk_full_keeps_an_earlier_report_whole(tmp_path, capsys, monkeypatch, fixed_run):
    out = tmp_path / "out"
    assert main(["report", fixed_run, "--out", str(out)]) == 0
    capsys.readouterr()
    before = {p: (out / p).read_bytes() for p in _files(out)}
    _disk_full_after(monkeypatch, 1)
    assert main(["report", fixed_run, "--out", str(out)]) == 2
    _one_line(capsys, "No space left on device")
    assert {p: (out / p).read_bytes() for p in _files(out)} == before
    assert os.listdir(tmp_path) == ["out"]


def _files(root):
    return sorted(os.path.relpath(os.path.join(r, f), root) for r, _, fs in os.walk(root)
                  for f in fs)
