"""Shared fixtures: paths to ../shared and small systems; what every test gets.

* ``../shared``: a test that reads it is marked ``shared`` (checked: an unmarked test that
  opens a file there, or starts a process naming it, fails). Without ../shared those tests
  skip, unless ``REQUIRE_SHARED=1`` (set by .ci/run): then the run stops at once with one line,
  and a ``shared`` test that skips anyway fails.
* isolation: every test runs with CHECKER_CACHE_DIR, XDG_CACHE_HOME, MPLCONFIGDIR, TMPDIR (and
  Python's tempfile), Dask's temporary directory and hypothesis's folder inside pytest's tmp
  dirs (before the first test: a tmp dir of the run, removed at its end), so a run writes
  nothing into the user's caches, the repository or /tmp (``python -m tests.outside_writes``
  lists what a run wrote elsewhere).
"""
from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

# One BLAS/OpenMP thread per test process: the suites are many small batched evaluations, where
# thread start-up costs more than it gains (and CI has 2 cores).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest
from hypothesis import HealthCheck, settings
from hypothesis.configuration import set_hypothesis_home_dir
from hypothesis.database import DirectoryBasedExampleDatabase

# Property-based fuzzing (tests/checker/io/test_fuzz_*.py): the default profile is derandomized
# and sized for CI (a few thousand cases, ~30 s in all); HYPOTHESIS_PROFILE=fuzz runs 25x more
# with fresh randomness (`make fuzz`).
settings.register_profile("default", deadline=None, derandomize=True, print_blob=True,
                          database=None,
                          suppress_health_check=[HealthCheck.too_slow,
                                                 HealthCheck.filter_too_much])
settings.register_profile("fuzz", parent=settings.get_profile("default"), derandomize=False,
                          database=DirectoryBasedExampleDatabase(".hypothesis/examples"))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
FUZZ_SCALE = 25 if os.environ.get("HYPOTHESIS_PROFILE") == "fuzz" else 1

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PAPER_ONNX = SHARED / "taxinet" / "AllInOne.onnx"
LINEARIZENN = SHARED / "vnncomp2024" / "linearizenn"
REQUIRE_SHARED = os.environ.get("REQUIRE_SHARED", "") not in ("", "0")


_RUN_TMP: list[Path] = []      # this process's own tmp dir, from configure to unconfigure


def pytest_configure(config) -> None:
    if REQUIRE_SHARED and not SHARED.is_dir():
        raise pytest.UsageError(f"REQUIRE_SHARED=1 but {SHARED} is missing: put the shared data "
                                f"beside the repository (../shared), or unset REQUIRE_SHARED to "
                                f"skip the tests marked 'shared'")
    # caches written before any test's fixtures run (collection, module fixtures): into a tmp
    # dir of this process, removed at the end; each test then gets its own (_isolated_caches).
    # onnxruntime keeps a database under $XDG_CACHE_HOME, hypothesis its constants in ./.hypothesis
    run_tmp = Path(tempfile.mkdtemp(prefix="nncs-tests-"))
    _RUN_TMP.append(run_tmp)
    # TMPDIR for libraries and processes (onnxruntime leaves a .ses file there); Python's own
    # tempfile keeps the system folder it has already chosen, so pytest's basetemp stays there
    tempfile.gettempdir()
    for key, sub in (("XDG_CACHE_HOME", "xdg"), ("CHECKER_CACHE_DIR", "nncs-checker"),
                     ("MPLCONFIGDIR", "mpl"), ("DASK_TEMPORARY_DIRECTORY", "dask"),
                     ("TMPDIR", "tmp")):
        (run_tmp / sub).mkdir()
        os.environ[key] = str(run_tmp / sub)
    if os.environ.get("HYPOTHESIS_PROFILE") != "fuzz":      # `make fuzz` keeps its database
        set_hypothesis_home_dir(run_tmp / "hypothesis")


def pytest_unconfigure(config) -> None:
    while _RUN_TMP:
        shutil.rmtree(_RUN_TMP.pop(), ignore_errors=True)


# ---- which tests read ../shared: an audit hook notes opens and process starts that name it
_shared_touched: list[str] = []


def _names_shared(arg) -> str | None:
    if isinstance(arg, (str, bytes, os.PathLike)):
        s = os.fsdecode(arg)
        if "shared" in s and os.path.abspath(s).startswith(str(SHARED)):
            return s
    elif isinstance(arg, (list, tuple)):
        for a in arg:
            hit = _names_shared(a)
            if hit:
                return hit
    return None


def _audit(event: str, args: tuple) -> None:
    if event == "open" and args:
        hit = _names_shared(args[0])
    elif event == "subprocess.Popen" and len(args) > 1:
        hit = _names_shared(args[1])
    else:
        return
    if hit and not _shared_touched:
        _shared_touched.append(hit)


sys.addaudithook(_audit)


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:            # the paper network's fixture reads ../shared
        if "paper_onnx" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.shared)


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item) -> None:
    _shared_touched.clear()
    if item.get_closest_marker("shared") is not None and not SHARED.is_dir():
        pytest.skip(f"{SHARED} is missing (REQUIRE_SHARED=1 makes this a failure)")


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    rep = outcome.get_result()
    marked = item.get_closest_marker("shared") is not None
    if rep.when == "teardown" or rep.failed:
        return
    if _shared_touched and not marked:
        rep.outcome = "failed"
        rep.longrepr = (f"{item.nodeid} reads ../shared ({_shared_touched[0]}) but is not "
                        f"marked shared: add @pytest.mark.shared")
    elif rep.skipped and marked and REQUIRE_SHARED:
        reason = rep.longrepr[2] if isinstance(rep.longrepr, tuple) else str(rep.longrepr)
        rep.outcome = "failed"
        rep.longrepr = f"REQUIRE_SHARED=1 but this shared test skipped: {reason}"


# ---- isolation: caches and temporary files inside pytest's tmp dirs
@pytest.fixture(scope="session", autouse=True)
def _session_tmp(tmp_path_factory):
    """TMPDIR / tempfile, Dask's temporary directory and matplotlib's config in the run's tmp."""
    base = tmp_path_factory.mktemp("session")
    saved = {k: os.environ.get(k) for k in ("TMPDIR", "DASK_TEMPORARY_DIRECTORY", "MPLCONFIGDIR")}
    for sub, key in (("tmp", "TMPDIR"), ("dask", "DASK_TEMPORARY_DIRECTORY"),
                     ("mpl", "MPLCONFIGDIR")):
        (base / sub).mkdir()
        os.environ[key] = str(base / sub)
    old_tempdir, tempfile.tempdir = tempfile.tempdir, str(base / "tmp")
    if "dask" in sys.modules:          # read from the environment only when dask is imported
        sys.modules["dask"].config.set({"temporary-directory": str(base / "dask")})
    yield base
    tempfile.tempdir = old_tempdir
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


@pytest.fixture(autouse=True)
def _isolated_caches(monkeypatch, tmp_path_factory, _session_tmp):
    """Per test: the checker's network cache and XDG caches in a fresh tmp directory."""
    home = tmp_path_factory.mktemp("cache", numbered=True)
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(home / "nncs-checker"))
    monkeypatch.setenv("XDG_CACHE_HOME", str(home))
    if "dask" in sys.modules:
        sys.modules["dask"].config.set({"temporary-directory": str(_session_tmp / "dask")})


@pytest.fixture
def paper_onnx() -> Path:
    """The paper's network; skips when ../shared is absent."""
    if not PAPER_ONNX.exists():
        pytest.skip("../shared/taxinet/AllInOne.onnx not present")
    return PAPER_ONNX
