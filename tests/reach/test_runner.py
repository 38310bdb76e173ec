"""The run layer: executors agree, lost workers cost only their chunks, one writer, one lock.

Dask tests use a real ``LocalCluster`` of 2 worker processes (``--scheduler local:2``).
"""
from __future__ import annotations

import os
import signal
import time

import pytest

from reach.base.cells import CellRecord, cell_name, cell_number, cell_numbers
from checker.errors import InputError
from reach.runner import (DaskExecutor, Job, LocalPoolExecutor, RunLock, chunked, drain,
                          make_executor)
from reach.store.run_store import RunStore
from tests.helpers import wait_until
from tests.reach.runner_jobs import setup_slow, work_failing, work_meeting, work_slow

CELLS = list(range(40))

# distributed's scheduler leaves a listening socket to the garbage collector when a
# LocalCluster closes (a ResourceWarning, raised from a finalizer): its own, not ours
pytestmark = [pytest.mark.filterwarnings("ignore::ResourceWarning"),
              pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _drain_all(executor, job, chunks, on_first=None) -> list[CellRecord]:
    got: list[CellRecord] = []

    def write(records: list[CellRecord]) -> None:
        if not got and on_first is not None:
            on_first(records)
        got.extend(records)

    try:
        drain(executor, job, chunks, write, progress=False)
    finally:
        executor.close()
    return got


def test_cell_id_codec_round_trips_and_rejects_other_forms():
    assert cell_number(cell_name(8256)) == 8256 and cell_numbers(["cell_1", "cell_20"]) == [1, 20]
    for bad in ("cell_", "cell_1_2", "8256", "Cell_3", "cell_-1"):
        with pytest.raises(ValueError, match="cell_<k>"):
            cell_number(bad)


def test_inline_and_pool_give_the_same_records(tmp_path):
    a = _drain_all(LocalPoolExecutor(1), Job("toy", {"seconds": 0.0}, setup_slow, work_slow),
                   chunked(CELLS, 7))
    meeting = Job("toy", {"seconds": 0.0, "folder": str(tmp_path), "workers": 2}, setup_slow,
                  work_meeting)
    b = _drain_all(LocalPoolExecutor(2), meeting, chunked(CELLS, 3))
    assert sorted((r.k, r.model["square"]) for r in a) == \
        sorted((r.k, r.model["square"]) for r in b) == [(k, k * k) for k in CELLS]
    assert len({r.stats["pid"] for r in b}) == 2      # both processes worked


def test_the_pool_serves_runs_of_the_same_job_until_closed(tmp_path):
    """Frontier rounds run one job after another: the same job reuses the pool's workers (no
    new imports), another job gets fresh ones, close() ends them, run_job leaves a given
    executor open and closes its own."""
    from reach.runner import run_job

    def meeting(seconds: float, folder: str) -> Job:
        # every worker of the first run signs in and takes a chunk, however late the loaded
        # machine starts it: otherwise the first run may see one pid and the second two
        (tmp_path / folder).mkdir(exist_ok=True)
        spec = {"seconds": seconds, "folder": str(tmp_path / folder), "workers": 2}
        return Job("toy", spec, setup_slow, work_meeting)

    job = meeting(0.0, "a")
    ex = LocalPoolExecutor(2)
    try:
        first = {r.stats["pid"] for recs in ex.run(job, chunked(CELLS, 4)) for r in recs}
        assert len(first) == 2
        again = meeting(0.0, "a")                                      # equal spec: same token
        second = {r.stats["pid"] for recs in ex.run(again, chunked(CELLS, 4)) for r in recs}
        assert second <= first and ex._pool is not None
        other = meeting(0.001, "b")
        third = {r.stats["pid"] for recs in ex.run(other, chunked(CELLS, 4)) for r in recs}
        assert not third & first                       # a new spec: workers started again
        got: list[CellRecord] = []
        run_job(job, chunked(CELLS, 4), got.extend, executor=ex, progress=False)
        assert sorted(r.k for r in got) == CELLS and ex._pool is not None   # left open
        pids = {r.stats["pid"] for r in got}
    finally:
        ex.close()
    assert ex._pool is None
    assert wait_until(lambda: not any(_pid_alive(p) for p in pids)), \
        "close() left workers running"                 # close() ended the workers
    with make_executor(2) as own:                      # the context manager closes too
        list(own.run(job, chunked(CELLS, 20)))
        assert own._pool is not None
    assert own._pool is None


def test_a_killed_pool_worker_costs_only_unfinished_chunks():
    job = Job("toy", {"seconds": 0.3}, setup_slow, work_slow)
    ex = LocalPoolExecutor(2)
    at_kill: set[int] = set()

    def kill_first(records: list[CellRecord]) -> None:
        at_kill.update(ex._pool._processes or {})      # the pool's workers when one is killed
        os.kill(records[0].stats["pid"], signal.SIGKILL)
    got = _drain_all(ex, job, chunked(CELLS, 2), on_first=kill_first)
    pids = {r.stats["pid"] for r in got}
    assert sorted(r.k for r in got) == CELLS            # every cell once, none twice
    # a fresh pool took over: workers that did not exist at the kill did the rest (counting
    # pids instead raced a late-starting worker on a loaded machine)
    assert at_kill and pids - at_kill


def test_a_failing_chunk_stops_the_run_with_its_error():
    job = Job("toy", {"seconds": 0.0}, setup_slow, work_failing)
    with pytest.raises(ZeroDivisionError, match="cell 13"):
        _drain_all(LocalPoolExecutor(2), job, chunked(CELLS, 4))


def test_scheduler_values_are_checked():
    for bad, word in (("local:0", "local:N"), ("local:x", "local:N"), ("nonsense", "address")):
        with pytest.raises(InputError, match=word):
            make_executor(None, bad)
    with pytest.raises(InputError, match="--workers"):
        make_executor(0, None)
    assert make_executor(None, None).workers == (os.cpu_count() or 1)


def test_lock_refuses_a_second_writer_and_frees_on_exit(tmp_path):
    with RunLock(str(tmp_path)):
        with pytest.raises(InputError, match=f"in use by another reach process .pid {os.getpid()}"):
            with RunLock(str(tmp_path)):
                pass
    with RunLock(str(tmp_path)):        # released: a later run may go on
        pass


def _model(k: int) -> dict:
    """A complete cell model (the store refuses a partial one when it is read)."""
    return {"id": f"cell_{k}", "index": [0, k], "box": [[0.0, 1.0], [k, k + 1.0]],
            "gamma": [[-0.5, 1.5], [k - 0.5, k + 1.5]], "slope": [0.0, -1.0], "intercept": 0.0,
            "U": [-0.1, 0.1], "bloat": 0.5, "successors": [], "leaves_grid": False,
            "status": "ok"}


def test_a_chunk_is_one_transaction(tmp_path):
    with RunStore.open(str(tmp_path), create=True) as st:
        st.put_records([CellRecord(1, _model(1)), CellRecord(2, _model(2))], "h")
        with pytest.raises(TypeError):      # the second record cannot be stored: neither is
            st.put_records([CellRecord(3, _model(3)), CellRecord(4, {"x": object()})], "h")
        assert st.done_cells("h") == {1, 2}
        with pytest.raises(InputError, match="cell_9"):
            st.update_records([CellRecord(1, {"verified_U": [0, 1]}), CellRecord(9, {})])
        assert "verified_U" not in st.cell(1)
        st.update_records([CellRecord(1, {"verified_U": [0, 1]})])
        assert st.cell(1)["verified_U"] == [0, 1]


# -- Dask: a real LocalCluster of 2 worker processes ------------------------------------------
@pytest.fixture(scope="module")
def dask_executor():
    ex = DaskExecutor("local:2")
    yield ex
    ex.close()


class _KeepOpen:
    """The module's one cluster, shared by the tests (drain's close() would end it)."""

    def __init__(self, ex: DaskExecutor) -> None:
        self.ex, self.workers, self.description = ex, ex.workers, ex.description

    def run(self, job, chunks):
        return self.ex.run(job, chunks)

    def close(self) -> None:
        pass


def test_dask_gives_the_records_of_the_local_pool(dask_executor):
    job = Job("toy", {"seconds": 0.0}, setup_slow, work_slow)
    a = _drain_all(LocalPoolExecutor(1), job, chunked(CELLS, 5))
    b = _drain_all(_KeepOpen(dask_executor), job, chunked(CELLS, 3))
    assert dask_executor.workers == 2
    assert sorted((r.k, r.model) for r in a) == sorted((r.k, r.model) for r in b)


def _worker_config(keys: tuple[str, ...]) -> list:
    import dask
    return [dask.config.get(k) for k in keys]


def test_local_dask_workers_run_with_the_quiet_housekeeping(dask_executor):
    from checker.runner.executors import QUIET_DASK_CONFIG

    keys = tuple(QUIET_DASK_CONFIG)
    seen = dask_executor.client.run(_worker_config, keys)
    assert len(seen) == 2
    for values in seen.values():
        assert values == [QUIET_DASK_CONFIG[k] for k in keys]
    assert QUIET_DASK_CONFIG["distributed.worker.profile.enabled"] is False


def test_a_killed_dask_worker_costs_only_its_chunks(dask_executor):
    job = Job("toy", {"seconds": 0.3}, setup_slow, work_slow)
    killed = []

    def kill_one(records: list[CellRecord]) -> None:
        pid = records[0].stats["pid"]
        killed.append(pid)
        os.kill(pid, signal.SIGKILL)

    got = _drain_all(_KeepOpen(dask_executor), job, chunked(CELLS, 2), on_first=kill_one)
    assert sorted(r.k for r in got) == CELLS            # every cell stored once
    assert killed and any(r.stats["pid"] != killed[0] for r in got)
    deadline = time.time() + 60                          # the nanny restarts the worker
    while len(dask_executor.client.scheduler_info()["workers"]) < 2 and time.time() < deadline:
        time.sleep(0.2)


def test_ctrl_c_stops_the_dask_run_and_keeps_what_was_written(dask_executor):
    job = Job("toy", {"seconds": 0.2}, setup_slow, work_slow)
    got: list[CellRecord] = []

    def write(records: list[CellRecord]) -> None:
        got.extend(records)
        if len(got) >= 4:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        drain(_KeepOpen(dask_executor), job, chunked(CELLS, 2), write, progress=False)
    assert 4 <= len(got) < len(CELLS)
    assert wait_until(lambda: not any(dask_executor.client.processing().values()),
                      interval_s=0.1), "tasks still running after Ctrl-C"   # the rest cancelled


# -- the drivers on the run layer -------------------------------------------------------------
def _cells_without_timing(run_dir: str) -> list:
    with RunStore.open(run_dir) as st:
        out = []
        for m, s in zip(st.cells(), st.all_stats()):
            out.append((m, {k: v for k, v in s.items() if k != "seconds"}))
        return out


@pytest.mark.slow
def test_a_dask_run_stores_the_cells_of_a_local_run(tmp_path, tiny_onnx):
    from reach.engine.reach_step.reachability import ReachOptions
    from reach.base.options import PipelineOptions
    from reach.passes.scaffold import RunRequest
    from reach.passes.analysis import run

    fast, cells = PipelineOptions(n_sims=12, n_regression=200), list(range(20, 32))
    a, b = str(tmp_path / "local"), str(tmp_path / "dask")
    ra = run(RunRequest(str(tiny_onnx), a, cells, workers=1, grid_shape=(8, 8), chunk_cells=5),
             fast, ReachOptions(), progress=False)
    rb = run(RunRequest(str(tiny_onnx), b, cells, grid_shape=(8, 8), chunk_cells=3,
                        scheduler="local:2"), fast, ReachOptions(), progress=False)
    assert ra.computed == rb.computed == 12 and ra.evaluations == rb.evaluations
    assert _cells_without_timing(a) == _cells_without_timing(b)
    with RunStore.open(a) as sa, RunStore.open(b) as sb:
        assert sa.meta()["options_hash"] == sb.meta()["options_hash"]


def test_a_second_run_on_a_folder_in_use_is_refused(tmp_path, tiny_onnx, capsys):
    from reach.cli.main import main

    out = tmp_path / "run"
    argv = ["run", "--network", str(tiny_onnx), "--out", str(out), "--grid", "4x4", "--cells",
            "0-1", "--n-sims", "12", "--n-regression", "200", "--workers", "1", "--no-progress"]
    with RunLock(str(out)):
        assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "in use by another reach process" in err
    with RunStore.open(str(out)) as st:
        assert st.n_cells() == 0                        # nothing was computed twice
    assert main(argv) == 0                              # once free, the run goes on
