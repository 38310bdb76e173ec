"""The one error boundary of reach, checker and vnngen: each handled failure, its line and code."""
from __future__ import annotations

import errno

import pytest

from checker.cli_boundary import run_cli
from checker.errors import InputError, SolverError, SoundnessViolation


def _raise(exc: BaseException):
    def command() -> int:
        raise exc
    return command


@pytest.mark.parametrize("exc, code, line", [
    (InputError("bad grid", where="--grid", fix="write 32x32"), 2,
     "prog: error: --grid: bad grid (fix: write 32x32)"),
    (SolverError("workers keep dying"), 1, "prog: error: workers keep dying"),
    (PermissionError(errno.EACCES, "Permission denied", "out.json"), 2,
     "prog: error: out.json: Permission denied"),
    (KeyboardInterrupt(), 130, "prog: stopped here"),
])
def test_each_handled_failure_is_one_line(exc, code, line, capsys):
    assert run_cli("prog", _raise(exc), "stopped here") == code
    err = capsys.readouterr().err
    assert err.startswith(line) and err.count("\n") == 1, err


def test_the_exit_status_of_a_command_is_kept(capsys):
    assert run_cli("prog", lambda: 1) == 1
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("exc", [SoundnessViolation("unsat contradicted"), ValueError("bug")])
def test_a_bug_keeps_its_traceback(exc):
    with pytest.raises(type(exc)):
        run_cli("prog", _raise(exc))
