"""A run killed hard takes its pool workers with it (no orphans computing unstored chunks)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from checker.runner.worker_exit import exit_with_parent

ROOT = Path(__file__).resolve().parents[2]


def _children(pid: int) -> list[int]:
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(v) for v in text.split()]


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_main_process_is_left_alone():
    """--workers 1 runs the initializer in the main process: it must outlive its shell."""
    assert exit_with_parent() is False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl is Linux only")
def test_sigkill_of_the_run_ends_its_workers(tmp_path):
    # sound 1 Hz bounds: a chunk of 64 cells takes the workers well over the 3 s allowed
    # below, so only the parent-death signal (not the end of a chunk) can stop them in time
    proc = subprocess.Popen([sys.executable, "-m", "reach.cli.main", "run", "--hz", "1",
                             "--cells", "0-2047", "--workers", "2", "--out",
                             str(tmp_path / "run"), "--no-progress"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        workers: list[int] = []
        deadline = time.time() + 60
        while time.time() < deadline and proc.poll() is None:
            # the pool's two workers (the spawn resource tracker is a child too)
            workers = [c for c in _children(proc.pid) if "spawn_main" in Path(
                f"/proc/{c}/cmdline").read_text(errors="replace")] if _children(proc.pid) else []
            if len(workers) >= 2:
                break
            time.sleep(0.2)
        assert len(workers) >= 2, "the run never started its workers"
        time.sleep(3.0)                     # let them load and start a chunk
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
        deadline = time.time() + 3
        while time.time() < deadline and any(_alive(w) for w in workers):
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers)
    finally:
        if proc.poll() is None:
            proc.kill()
