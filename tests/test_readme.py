"""The README's five-minute tour runs as written, in a fresh folder, on the embedded network."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def _tour() -> list[list[str]]:
    """The commands of the README's tour block, comments dropped."""
    text = README.read_text()
    block = text[text.index("## A five-minute tour"):]
    code = re.search(r"```\n(.*?)```", block, flags=re.S).group(1)
    return [shlex.split(line.split("#")[0]) for line in code.splitlines()
            if line.split("#")[0].strip()]


def test_readme_is_short_and_links_exist():
    text = README.read_text()
    assert len(text.splitlines()) <= 200
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        if not target.startswith("http"):
            assert (README.parent / target).exists(), target


def test_tour_names_every_step():
    cmds = [c[:2] for c in _tour()]
    for step in (["reach", "run"], ["reach", "show"], ["reach", "plot"], ["reach", "certify"],
                 ["reach", "summary"], ["vnngen", "export"], ["vnngen", "check"],
                 ["checker", "batch"]):
        assert step in cmds, step


@pytest.mark.slow
def test_tour_runs_as_written(tmp_path, monkeypatch, capsys):
    from checker.cli import main as checker_main
    from reach.cli.main import main as reach_main
    from vnngen.cli import main as vnngen_main

    mains = {"reach": reach_main, "vnngen": vnngen_main, "checker": checker_main}
    monkeypatch.chdir(tmp_path)
    printed = {}
    for cmd in _tour():
        rc = mains[cmd[0]](cmd[1:])
        out = capsys.readouterr()
        assert rc == 0, (cmd, out.err[-2000:])
        printed[" ".join(cmd[:2])] = out.out
    assert "P1 certified:" in printed["reach summary"]
    assert "valid" in printed["vnngen check"]
