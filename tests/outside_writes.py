"""List what a test run writes outside its tmp dirs (the suite must write nothing there).

    python -m tests.outside_writes                 # the suite as `make test` runs it
    python -m tests.outside_writes -- -n 0 tests/checker/test_cli.py

Runs pytest with a fresh, empty $HOME and $TMPDIR and ``--basetemp`` in that TMPDIR (tests/
conftest.py also points tempfile, Dask's temporary directory, the checker's cache, XDG caches
and hypothesis's folder into pytest's tmp), then lists

* every file or folder created in that $HOME (the user's caches and configs),
* every one in that $TMPDIR outside the basetemp (the system temp folder as the run sees it),
* every one created or changed in the repository, except Python's and numba's bytecode caches
  (``__pycache__``) and pytest's ``.pytest_cache``, which git ignores and every import or run
  makes;

exit status 1 when any is listed. What a run might write to a hard-coded /tmp or /dev/shm is
listed too, as a note: on a shared machine other processes write there at the same time.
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


def _changed(top: Path, since: float, exclude: tuple[Path, ...] = ()) -> list[str]:
    """Paths under top (not under exclude, not in ALLOWED_NAMES) changed after ``since``."""
    out: list[str] = []
    if not top.is_dir():
        return out
    for dirpath, dirnames, filenames in os.walk(top, onerror=lambda e: None):
        d = Path(dirpath)
        dirnames[:] = [n for n in dirnames if n not in ALLOWED_NAMES
                       and not (d == ROOT and n in SKIP_IN_REPO)
                       and (d / n) not in exclude and not (d / n).is_symlink()]
        for n in dirnames + filenames:
            p = d / n
            try:
                st = p.lstat()
            except OSError:
                continue
            if max(st.st_mtime, st.st_ctime) > since:
                out.append(str(p))
    return out


def _leaves(paths: list[str]) -> list[str]:
    """The deepest paths: a folder whose only change is a listed child is noise."""
    return sorted(p for p in paths if not any(q.startswith(p + os.sep) for q in paths))


def main(argv: list[str]) -> int:
    args = argv[argv.index("--") + 1:] if "--" in argv else ["-q", "-n", "2", "--dist",
                                                            "loadscope"]
    fresh = Path(tempfile.mkdtemp(prefix="nncs-outside-writes-"))
    home, tmp = fresh / "home", fresh / "tmp"
    home.mkdir()
    tmp.mkdir()
    base = tmp / "basetemp"
    start = time.time() - 1.0
    env = dict(os.environ, HOME=str(home), TMPDIR=str(tmp))
    rc = subprocess.call([sys.executable, "-m", "pytest", *args, "--basetemp", str(base)],
                         cwd=ROOT, env=env)
    found = {"$HOME": _changed(home, 0.0),
             "$TMPDIR": _changed(tmp, 0.0, exclude=(base,)),
             "repository": _changed(ROOT, start)}
    note = [p for top in (Path("/tmp"), Path("/var/tmp"), Path("/dev/shm"))
            for p in _changed(top, start, exclude=(fresh,)) if "/pytest-of-" not in p]
    total = 0
    print(f"pytest exit status {rc}")
    for where, paths in found.items():
        leaves = _leaves(paths)
        total += len(leaves)
        print(f"{len(leaves)} path(s) written in the run's {where} outside its tmp dirs")
        for p in leaves:
            print("  " + p)
    leaves = _leaves(note)
    print(f"note: {len(leaves)} path(s) changed meanwhile under /tmp, /var/tmp, /dev/shm "
          f"(this run or any other process of the machine)")
    for p in leaves:
        print("  " + p)
    return 1 if total else 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
