"""The vnngen doc's examples (docs/vnngen.md) run (those that need only ../shared), as written."""
from __future__ import annotations

import re
import shlex
from pathlib import Path

import pytest

from tests.conftest import SHARED
from vnngen.cli import main

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "docs" / "vnngen.md"


def _commands() -> list[list[str]]:
    """``vnngen ...`` lines of the vnngen doc (continuations joined)."""
    text = README.read_text()
    block = text[text.index("<!-- SECTION vnngen -->"):text.index("<!-- END vnngen -->")]
    code = "\n".join(re.findall(r"```\n(.*?)```", block, flags=re.S))
    code = code.replace("\\\n", " ")
    return [shlex.split(ln.split("#")[0])[1:] for ln in code.splitlines()
            if ln.startswith("vnngen ")]


def test_readme_lists_the_commands():
    cmds = _commands()
    assert any(c[0] == "export" and "percell" in c for c in cmds)
    assert any(c[0] == "check" for c in cmds)


@pytest.mark.shared
def test_readme_paper_example_runs(tmp_path, monkeypatch, capsys):
    if not (SHARED / "taxinet" / "paper_cells.json").exists():
        pytest.skip("../shared absent")
    monkeypatch.chdir(ROOT)          # ../shared paths are relative to the repo root
    [cmd] = [c for c in _commands() if "paper_cells.json" in " ".join(c)]
    out = cmd.index("--out") + 1
    target = str(tmp_path / cmd[out])
    cmd[out] = target
    assert main(cmd + ["--no-progress"]) == 0
    assert main(["check", target]) == 0
    assert "valid: 10 instances" in capsys.readouterr().out
