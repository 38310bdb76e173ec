"""CPU that an idle ``LocalCluster`` of 2 workers burns in 20 s, with Dask's defaults and with the
run layer's :data:`checker.runner.executors.QUIET_DASK_CONFIG` (BENCHMARKS.md, "run layer").

``python -m perf.dask_idle_cpu default`` or ``... quiet``: per process of the tree (this client
with its in-process scheduler, the workers), CPU-seconds over 20 s of doing nothing.
"""
from __future__ import annotations

import sys
import time

import dask
import psutil
from distributed import Client, LocalCluster

from checker.runner.executors import QUIET_DASK_CONFIG


def _cpu_by_process() -> dict[int, tuple[str, float]]:
    me = psutil.Process()
    out = {}
    for p in [me, *me.children(recursive=True)]:
        t = p.cpu_times()
        out[p.pid] = (" ".join(p.cmdline())[-40:], t.user + t.system)
    return out


def main(mode: str) -> None:
    """Print each process's CPU-seconds over 20 idle seconds, and the total."""
    dask.config.set({"distributed.worker.daemon": False,
                     **(QUIET_DASK_CONFIG if mode == "quiet" else {})})
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0", silence_logs=40) as cluster, Client(cluster):
        time.sleep(3)
        before = _cpu_by_process()
        time.sleep(20)
        after = _cpu_by_process()
    used = {pid: cpu - before.get(pid, ("", 0.0))[1] for pid, (_, cpu) in after.items()}
    for pid, cpu in used.items():
        print(f"{mode}: {after[pid][0]:40s} {cpu:5.2f} CPU-s")
    print(f"{mode}: total {sum(used.values()):.2f} CPU-s in 20 s")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "default")
