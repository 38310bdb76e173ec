"""∞ Hz pipeline on the paper's network: wall time, peak memory, network evaluations, floor ratio.

Runs ``reach run`` as a subprocess (the whole process tree is what a user waits for) on
``REACH_BENCH_CELLS`` cells (default ``all`` = 16384; a slice such as ``512`` picks that many
cells spread evenly over the grid and the full-grid time is extrapolated linearly, said so in
the table) with ``REACH_BENCH_WORKERS`` workers (default 2), once per γ rule in ``REACH_BENCH_RULES`` (default
``uniform,escape``: the paper's rule and ours, one column each). Peak memory is the largest sum of
RSS over the CLI process and its workers, sampled every 0.1 s from /proc, and also the largest
single process (``getrusage(RUSAGE_CHILDREN)``).

CPU time (user + sys of the whole tree, ``RUSAGE_CHILDREN``) is reported too: on a machine shared
with other jobs the wall time measures the neighbours, the CPU time (divided by the cores used)
estimates the wall time on idle cores.

Floor: network evaluations × multiply-adds per evaluation ÷ this machine's float32 matmul rate
per core, measured in the same command (torch, 4096×256 @ 256×256), divided by the cores used. The ratio wall / floor says
how much the pipeline costs beyond evaluating the network it must evaluate.
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PAPER_ONNX = ROOT.parent / "shared" / "taxinet" / "AllInOne.onnx"


def _matmul_macs_per_cpu_s(seconds: float = 2.0) -> float:
    """float32 multiply-adds per CPU-second of one core: 4096×256 @ 256×256 on one thread.

    Timed in CPU time of this (single-threaded) process, so neighbours on a shared machine
    lower it little; the wall-time floor on C cores is the CPU floor divided by C.
    """
    import torch

    torch.set_num_threads(1)
    a, b = torch.rand(4096, 256), torch.rand(256, 256)
    for _ in range(5):
        a @ b
    n, t0 = 0, time.process_time()
    while time.process_time() - t0 < seconds:
        a @ b
        n += 1
    return n * 4096 * 256 * 256 / (time.process_time() - t0)


def _tree_rss(pid: int) -> int:
    """Sum of RSS (bytes) of pid and its descendants, from /proc."""
    total, todo = 0, [pid]
    page = os.sysconf("SC_PAGE_SIZE")
    while todo:
        p = todo.pop()
        try:
            with open(f"/proc/{p}/statm") as fh:
                total += int(fh.read().split()[1]) * page
            with open(f"/proc/{p}/task/{p}/children") as fh:
                todo.extend(int(c) for c in fh.read().split())
        except (OSError, ValueError):
            continue
    return total


def _cells_spec(n_cells: str) -> tuple[str, int]:
    """SPEC for the CLI and the number of cells it names."""
    if n_cells == "all":
        return "all", 16384
    n = int(n_cells)
    step = 16384 / n
    ids = sorted({int(i * step + step / 2) for i in range(n)})
    return ",".join(map(str, ids)), len(ids)


def _measure(spec: str, n: int, workers: int, rule: str) -> dict:
    """One `reach run` subprocess over ``spec`` with γ rule ``rule``: its whole-tree figures."""
    from reach.results.summary import run_summary as summarize

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "run")
        cmd = [sys.executable, "-m", "reach.cli.main", "run", "--network", str(PAPER_ONNX), "--out",
               out, "--cells", spec, "--workers", str(workers), "--gamma-growth", rule,
               "--no-progress"]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        cpu0 = before.ru_utime + before.ru_stime
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)
        peak = 0
        while proc.poll() is None:
            peak = max(peak, _tree_rss(proc.pid))
            time.sleep(0.1)
        wall = time.perf_counter() - t0
        stdout, stderr = proc.communicate()
        if proc.returncode != 0:
            raise RuntimeError(f"reach run failed ({proc.returncode}): {stderr.strip()[-2000:]}")
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime - cpu0, "peak": peak,
                "single": usage.ru_maxrss * 1024, "summary": summarize(out),
                "stdout": stdout.strip(), "load": load}


def _rows(m: dict, n: int, workers: int, cores: int, macs: int, rate: float) -> list[tuple]:
    s, wall, cpu = m["summary"], m["wall"], m["cpu"]
    evals = s["evaluations"]
    floor_cpu = evals * macs / rate
    floor = floor_cpu / cores
    full = wall * 16384 / n
    rows = [
        ("load average at start", f"{m['load']:.1f}"),
        ("wall time", f"{wall:.1f} s"),
        ("full-grid wall time" + (" (extrapolated)" if n != 16384 else ""),
         f"{full:.0f} s = {full / 60:.1f} min (target <= 30 min)"),
        ("CPU time, all processes (user + sys)", f"{cpu:.1f} s ({cpu / n * 1000:.0f} ms per cell)"),
        ("full-grid estimate on 2 idle cores (CPU time / 2)",
         f"{cpu * 16384 / n / 2:.0f} s = {cpu * 16384 / n / 120:.1f} min"),
        ("peak memory, process tree", f"{m['peak'] / 2**30:.2f} GiB (target <= 4 GB)"),
        ("peak memory, largest process", f"{m['single'] / 2**30:.2f} GiB"),
        ("network evaluations", f"{evals:,} ({evals / n:,.0f} per cell)"),
        ("network-evaluation floor", f"{floor_cpu:.1f} CPU-s = {floor:.1f} s on {cores} cores"),
        ("wall / floor", f"{wall / floor:.2f} (target <= 2)"),
        ("CPU time / CPU floor", f"{cpu / floor_cpu:.2f}"),
        ("unresolved cells", str(s["unresolved"])),
    ]
    if s["p1"]["complete"]:
        rows.append(("P1 safe cells", f"{s['p1']['safe_percent']:.2f} % (paper: 84 %)"))
        p2 = s["p2"]
        rows.append(("P2", (f"converged at step {p2['converged_step']}" if p2["converged"]
                            else "not converged") + f" ({p2['cells_per_step'][-1]} cells)"))
    return rows


def run() -> str:
    """The Markdown section of BENCHMARKS.md: one column per γ rule (REACH_BENCH_RULES)."""
    from checker.io.onnx_graph import load_network
    from reach.engine.abstraction.network_eval import macs_per_evaluation

    if not PAPER_ONNX.exists():
        return "## reach pipeline (∞ Hz)\n\nskipped: ../shared/taxinet/AllInOne.onnx not present\n"
    spec, n = _cells_spec(os.environ.get("REACH_BENCH_CELLS", "all"))
    workers = int(os.environ.get("REACH_BENCH_WORKERS", "2"))
    rules = os.environ.get("REACH_BENCH_RULES", "uniform,escape").split(",")
    macs = macs_per_evaluation(load_network(str(PAPER_ONNX)))
    rate = _matmul_macs_per_cpu_s()
    cores = min(workers, os.cpu_count() or 1)
    measured = {rule: _measure(spec, n, workers, rule) for rule in rules}
    table = {rule: _rows(m, n, workers, cores, macs, rate) for rule, m in measured.items()}
    names = [name for name, _ in table[rules[0]]]
    head = "| figure | " + " | ".join(f"`--gamma-growth {r}`" for r in rules) + " |"
    lines = [head, "|---" * (len(rules) + 1) + "|"]
    for i, name in enumerate(names):
        lines.append(f"| {name} | " + " | ".join(table[r][i][1] for r in rules) + " |")
    said = "; ".join(f"{r}: `{m['stdout']}`" for r, m in measured.items())
    scope = ("all 16384 cells" if n == 16384 else
             f"{n} cells spread evenly over the grid (full grid extrapolated)")
    return ("## reach pipeline (∞ Hz, AllInOne.onnx)\n\n"
            f"`reach run --network ../shared/taxinet/AllInOne.onnx --workers {workers} "
            f"--gamma-growth RULE` as a subprocess on {scope}; {macs:,} multiply-adds per "
            f"evaluation, float32 matmul rate {rate / 1e9:.1f} GMAC per CPU-second of one core "
            "(measured in the same command). The machine is shared, so wall times are noisy; "
            "CPU time is not.\n\n" + "\n".join(lines) + f"\n\nCLI said: {said}\n")


if __name__ == "__main__":
    print(run())
