"""Every --help of reach, vnngen and checker renders as plain text and starts cheaply.

Each command and subcommand's --help runs in-process through the package's ``main`` (the same
path as the console script); its output must carry no argparse escape (``%%``), no reST markup
left from docstrings, no issue-tracker references, and, where it has an epilog, an example.
Start-up is checked by imports, not by a timer: the three cli modules must import without
numpy, onnx, torch or scipy, which load only when a command runs.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import pytest

_ROOT = Path(__file__).resolve().parents[1]
_FORBIDDEN = ("%%", "``", ":class:", ":func:", ":mod:", "issue ")
_HEAVY = ("numpy", "onnx", "onnxruntime", "torch", "scipy")


def _parsers() -> dict[str, argparse.ArgumentParser]:
    from checker.cli import _parser as checker_parser
    from reach.cli.main import _parser as reach_parser
    from vnngen.cli import build_parser as vnngen_parser
    return {"reach": reach_parser(), "vnngen": vnngen_parser(), "checker": checker_parser()}


def _commands(parser: argparse.ArgumentParser, path: tuple[str, ...]):
    """(argv prefix, parser) for the parser and every subcommand below it."""
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            seen: set[int] = set()
            for name, sub in action.choices.items():
                if id(sub) not in seen:                  # aliases share one parser
                    seen.add(id(sub))
                    yield from _commands(sub, (*path, name))


def _all_commands() -> list[tuple[str, ...]]:
    return [path for prog, p in _parsers().items() for path, _ in _commands(p, (prog,))]


def _main(prog: str):
    if prog == "reach":
        from reach.cli.main import main
    elif prog == "vnngen":
        from vnngen.cli import main
    else:
        from checker.cli import main
    return main


def _help_text(path: tuple[str, ...], capsys) -> str:
    try:
        rc = _main(path[0])([*path[1:], "--help"])
    except SystemExit as exc:                  # argparse exits 0 after printing --help
        rc = exc.code
    assert rc in (0, None), f"{' '.join(path)} --help exited {rc}"
    return capsys.readouterr().out


def test_every_cli_has_subcommands():
    paths = _all_commands()
    for prog in ("reach", "vnngen", "checker"):
        assert sum(p[0] == prog for p in paths) > 2, paths


@pytest.mark.parametrize("path", _all_commands(), ids=" ".join)
def test_help_renders_plain_text(path, capsys):
    text = _help_text(path, capsys)
    assert text.startswith("usage:"), text[:200]
    bad = [s for s in _FORBIDDEN if s in text]
    assert not bad, f"`{' '.join(path)} --help` prints {bad}:\n{text}"


@pytest.mark.parametrize("path", _all_commands(), ids=" ".join)
def test_epilog_teaches_with_an_example(path):
    prog, *rest = path
    parser = dict(_commands(_parsers()[prog], (prog,)))[path]
    if parser.epilog:
        assert "example" in parser.epilog.lower(), f"{' '.join(path)}: epilog has no example"


def test_cli_modules_import_no_heavy_package():
    """Importing the cli modules loads neither the array nor the ONNX stack."""
    code = ("import sys; import vnngen.cli, reach.cli.main, checker.cli; "
            f"print(' '.join(m for m in {_HEAVY!r} if m in sys.modules))")
    assert _run(code) == [], "imported by the cli modules"


@pytest.mark.parametrize("prog", ["reach", "vnngen", "checker"])
def test_help_loads_no_heavy_package(prog):
    """`PROG --help` builds every subcommand's parser: that too must stay light."""
    code = (f"import sys; from {prog}.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            f"print(' '.join(m for m in {_HEAVY!r} if m in sys.modules), file=sys.stderr)")
    assert _run(code, stderr=True) == [], f"imported by `{prog} --help`"


def _run(code: str, stderr: bool = False) -> list[str]:
    out = subprocess.run([sys.executable, "-c", code], cwd=_ROOT, capture_output=True,
                         text=True, check=True, env={"PYTHONPATH": str(_ROOT), "PATH": ""})
    return (out.stderr if stderr else out.stdout).split()
