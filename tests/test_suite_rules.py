"""The suite's own rules (tests/conftest.py), checked on a throw-away copy of the layout.

A copy of tests/conftest.py in tmp/repo/tests with a few tiny tests, and tmp/shared present or
not, run by a pytest subprocess:
* REQUIRE_SHARED=1 without ../shared stops the run at once with one line (no skips);
* a test that reads ../shared without the ``shared`` mark fails, with the mark it passes;
* with REQUIRE_SHARED=1 a ``shared`` test that skips anyway fails;
* the caches a run would write (the checker's, XDG's, tempfile's) point into pytest's tmp.
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

CONFTEST = Path(__file__).with_name("conftest.py")

TESTS = '''
import os, tempfile
from pathlib import Path
import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"


def test_reads_shared_unmarked():
    (SHARED / "data.txt").read_text()


@pytest.mark.shared
def test_reads_shared_marked():
    assert (SHARED / "data.txt").read_text() == "x"


@pytest.mark.shared
def test_shared_but_skips():
    pytest.skip("a file of ../shared is missing")


def test_plain(tmp_path_factory):
    base = str(tmp_path_factory.getbasetemp())
    for key in ("CHECKER_CACHE_DIR", "XDG_CACHE_HOME", "TMPDIR", "DASK_TEMPORARY_DIRECTORY"):
        assert os.environ[key].startswith(base), key
    assert tempfile.gettempdir().startswith(base)
'''


def _layout(tmp_path: Path, shared: bool) -> Path:
    repo = tmp_path / "repo"
    (repo / "tests").mkdir(parents=True)
    shutil.copy(CONFTEST, repo / "tests" / "conftest.py")
    (repo / "tests" / "test_layout.py").write_text(TESTS)
    (repo / "pytest.ini").write_text("[pytest]\nmarkers =\n    shared: needs ../shared\n")
    if shared:
        (tmp_path / "shared").mkdir()
        (tmp_path / "shared" / "data.txt").write_text("x")
    return repo


def _pytest(repo: Path, require: bool, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "REQUIRE_SHARED"}
    if require:
        env["REQUIRE_SHARED"] = "1"
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           "-p", "no:xdist", "-rA", *args], cwd=repo, env=env,
                          capture_output=True, text=True, timeout=300)


def test_require_shared_without_shared_stops_in_one_line(tmp_path):
    r = _pytest(_layout(tmp_path, shared=False), True)
    assert r.returncode != 0
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert len(lines) == 1 and "REQUIRE_SHARED=1" in lines[0] and "shared is missing" in lines[0]


def test_without_shared_the_marked_tests_skip(tmp_path):
    r = _pytest(_layout(tmp_path, shared=False), False, "-k", "reads_shared_marked or plain")
    assert r.returncode == 0, r.stdout
    assert "1 passed, 1 skipped" in r.stdout


def test_unmarked_readers_fail_and_skips_fail_under_require_shared(tmp_path):
    r = _pytest(_layout(tmp_path, shared=True), True)
    out = r.stdout
    assert r.returncode == 1, out
    assert "FAILED tests/test_layout.py::test_reads_shared_unmarked" in out
    assert "is not marked shared" in out
    assert "FAILED tests/test_layout.py::test_shared_but_skips" in out
    assert "PASSED tests/test_layout.py::test_reads_shared_marked" in out
    assert "PASSED tests/test_layout.py::test_plain" in out
