"""The checker doc's examples (docs/checker.md) run (those on ../shared; batch over all 60 only under slow)."""
from __future__ import annotations

import json
import re
import shlex
from pathlib import Path

import pytest

from checker.cli import main
from tests.conftest import LINEARIZENN

README = Path(__file__).resolve().parents[2] / "docs" / "checker.md"


def _examples() -> list[str]:
    text = README.read_text()
    block = text[text.index("<!-- SECTION checker -->"):text.index("<!-- END checker -->")]
    lines = []
    for line in block.splitlines():
        line = line.split("#")[0].strip()
        if line.startswith("checker ") and "$L" in line or line == "checker verify --help":
            lines.append(line.replace("$L", str(LINEARIZENN)))
    return lines


EXAMPLES = _examples()


def test_readme_lists_every_command():
    assert any(e.startswith("checker verify") and "--json" in e for e in EXAMPLES)
    assert any(e.startswith("checker batch") for e in EXAMPLES)
    text = README.read_text()
    for needle in ("--bench", "--run", "run_instance.sh", "prepare_instance.sh",
                   "install_tool.sh"):
        assert needle in text


@pytest.mark.shared
@pytest.mark.parametrize("line", [e for e in EXAMPLES if e.startswith("checker verify")])
def test_readme_verify_examples(line, capsys, tmp_path, monkeypatch):
    if not LINEARIZENN.exists():
        pytest.skip("linearizenn not present")
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path))
    rc = main(shlex.split(line)[1:])
    out = capsys.readouterr().out
    assert rc == 0
    if "--json" in line:
        assert json.loads(out)["result"] == "sat"
    elif "--help" not in line:
        expected = "sat" if re.search(r"prop_10_10\.vnnlib", line) else "unsat"
        assert out == expected + "\n"


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.parametrize("line", [e for e in EXAMPLES if e.startswith("checker batch")])
def test_readme_batch_examples(line, capsys, tmp_path, monkeypatch):
    if not LINEARIZENN.exists():
        pytest.skip("linearizenn not present")
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path))
    monkeypatch.chdir(tmp_path)            # a relative --results file lands here, not in the repo
    assert main(shlex.split(line)[1:]) == 0
    out = capsys.readouterr().out.splitlines()
    last = json.loads(out[-1])["summary"] if "--json" in line else out[-1]
    assert (last["sat"], last["unsat"]) == (1, 59) if isinstance(last, dict) else \
        last.startswith("60 instances: 1 sat, 59 unsat")
