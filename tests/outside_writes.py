"""List what a test run writes outside its tmp dirs (the suite must write nothing there).

    python -m tests.outside_writes                 # the suite as `make test` runs it
    python -m tests.outside_writes -- -n 0 tests/checker/test_cli.py

Runs pytest with ``--basetemp`` in a fresh folder (tests/conftest.py also points TMPDIR,
tempfile, Dask's temporary directory, the checker's cache and XDG caches there), then lists
every file or folder created or changed after the run started under the places a run could
leak into: $HOME, the system temp folders (/tmp, /var/tmp, /dev/shm) and the repository. Not
counted: the basetemp itself, Python's and numba's bytecode caches (``__pycache__``) and
pytest's own ``.pytest_cache``, which git ignores and every import or run makes. Exit status 1
when anything is listed. Other processes of the machine writing to /tmp at the same time are
listed too: read the list.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ALLOWED_NAMES = {"__pycache__", ".pytest_cache", ".git"}
SKIP_IN_REPO = {".venv"}


def _changed(top: Path, since: float, exclude: Path) -> list[str]:
    """Paths under top (not under exclude, not in ALLOWED_NAMES) changed after ``since``."""
    out: list[str] = []
    if not top.is_dir():
        return out
    for dirpath, dirnames, filenames in os.walk(top, onerror=lambda e: None):
        d = Path(dirpath)
        dirnames[:] = [n for n in dirnames if n not in ALLOWED_NAMES
                       and not (d == ROOT and n in SKIP_IN_REPO)
                       and (d / n) != exclude and not (d / n).is_symlink()]
        for n in dirnames + filenames:
            p = d / n
            try:
                st = p.lstat()
            except OSError:
                continue
            if max(st.st_mtime, st.st_ctime) > since:
                out.append(str(p))
    return out


def main(argv: list[str]) -> int:
    args = argv[argv.index("--") + 1:] if "--" in argv else ["-q", "-n", "2", "--dist",
                                                            "loadscope"]
    base = Path(tempfile.mkdtemp(prefix="nncs-outside-writes-"))
    start = time.time() - 1.0
    rc = subprocess.call([sys.executable, "-m", "pytest", *args, "--basetemp",
                          str(base / "pytest")], cwd=ROOT)
    tops = [Path.home(), Path("/tmp"), Path("/var/tmp"), Path("/dev/shm"), ROOT]
    found: list[str] = []
    for top in tops:
        for p in _changed(top, start, base):
            if not p.startswith(str(base)) and p not in found and not (
                    top != ROOT and p.startswith(str(ROOT))):
                found.append(p)
    # folders whose only change is a listed child are noise: keep the deepest paths
    leaves = [p for p in found if not any(q.startswith(p + os.sep) for q in found)]
    print(f"pytest exit status {rc}; {len(leaves)} path(s) written outside {base}:")
    for p in sorted(leaves):
        print("  " + p)
    return 1 if leaves else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
