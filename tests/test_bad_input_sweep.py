"""The README's promise for every command: bad input is one line on stderr and exit status 2.

Each command is given what a user may mistype: a binary file, a text file, an empty folder or
a missing path where a run, a benchmark, a network or a property is expected, and an unknown
flag. None may print a traceback or more than one line.
"""
from __future__ import annotations

import contextlib
import io

import pytest

from checker.cli import main as checker
from reach.cli import main as reach
from vnngen.cli import main as vnngen

KINDS = ["binary", "text", "empty_dir", "missing"]


@pytest.fixture
def bad(tmp_path, request):
    kind = request.param
    p = tmp_path / f"bad_{kind}"
    if kind == "binary":
        p.write_bytes(bytes(range(256)) * 12)
    elif kind == "text":
        p.write_text("hello\n")
    elif kind == "empty_dir":
        p.mkdir()
    return str(p)


def _commands(b: str, out: str):
    return [
        (reach, ["show", b, "cell_0"]), (reach, ["summary", b]), (reach, ["gap", b]),
        (reach, ["verify", b, "--timeout", "1"]), (reach, ["table", b]),
        (reach, ["refine-list", b, "--u-from-bounds", b]),
        (reach, ["plot", b, "--out", out]), (reach, ["report", b, "--out", out]),
        (reach, ["bounds-check", b]), (reach, ["bounds-compare", b, b]),
        (reach, ["run", "--network", b, "--out", out, "--grid", "4x4"]),
        (vnngen, ["export", "--models", b, "--out", out]),
        (vnngen, ["export", "--run", b, "--out", out]),
        (checker, ["verify", b, b]), (checker, ["batch", b]),
        (checker, ["verify", "cell_0", "--bench", b]), (checker, ["verify", "cell_0", "--run", b]),
        (checker, ["verify", b, b, "--config", b]),
    ]


def _call(fn, argv):
    err, out = io.StringIO(), io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        rc = fn(argv)
    return rc, err.getvalue()


@pytest.mark.parametrize("bad", KINDS, indirect=True)
def test_every_command_refuses_a_bad_path_in_one_line(bad, tmp_path):
    for fn, argv in _commands(bad, str(tmp_path / "out")):
        rc, err = _call(fn, argv)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert rc == 2 and len(lines) == 1 and "Traceback" not in err, (argv, rc, err)
        assert "error:" in lines[0] and "(fix: " in lines[0], (argv, err)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("fn, argv", [
    (reach, ["run", "--bogus"]), (reach, []), (reach, ["show"]), (checker, ["verify"]),
    (checker, ["batch", "a", "b"]), (vnngen, ["export"]), (vnngen, ["export", "--form", "x"]),
    (reach, ["run", "--workers", "two"]),
])
def test_usage_errors_are_one_line(fn, argv, capsys):
    try:
        rc = fn(argv)
    except SystemExit as exc:              # reach and vnngen let argparse exit
        rc = exc.code
    err = capsys.readouterr().err
    assert rc == 2 and len(err.strip().splitlines()) == 1, err
    assert "error:" in err and "--help" in err
