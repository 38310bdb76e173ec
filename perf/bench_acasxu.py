"""The checker on the ACAS Xu sample (12 instances of VNN-COMP `acasxu_2023`), beside Marabou.

One process per instance, as the competition runs it: ``checker verify NET PROP --timeout 116
--json`` (wall time around the whole process, start-up and reading included). Every verdict is
compared with ``expected.csv`` (the verdicts all solvers agreed on) and every ``sat``
counterexample is re-run through onnxruntime here. Target: all 12 decided, none over 116 s, all
together <= 180 s on 2 cores.

Marabou (``maraboupy``, a bench-only dependency from ``requirements-bench.lock``, installed by
``make bench`` into the project's venv, never needed at run time) decides the same instances in
the same run, one process per instance with the same time limit, through
:mod:`perf.marabou_runner`; its column is left out, saying why, when maraboupy does not import.

``$BENCH_ACASXU_LIMIT`` runs only the first N instances (a smoke test of this script, never a
reported figure; the section then says so).
"""
from __future__ import annotations

import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ACASXU = ROOT.parent / "shared" / "acasxu_dev"
TIMEOUT_S = 116


def instances(limit: int | None = None) -> list[tuple[str, str, str]]:
    """(onnx, vnnlib, expected) rows of the sample's expected.csv."""
    with open(ACASXU / "expected.csv", newline="") as fh:
        rows = [(r["onnx"], r["vnnlib"], r["expected"]) for r in csv.DictReader(fh)]
    return rows[:limit] if limit else rows


def _process(cmd: list[str], limit_s: float) -> tuple[float, float, str, int]:
    """(wall s, CPU s of the process tree, stdout, exit status) of one command, killed after
    limit_s + 30 s. The CPU time is what a loaded machine does not inflate."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    t0 = time.perf_counter()
    with tempfile.TemporaryFile("w+") as out:
        proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.DEVNULL, text=True)
        deadline = t0 + limit_s + 30
        while True:
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
            if pid:
                break
            if time.perf_counter() > deadline:
                proc.kill()
            time.sleep(0.05)
        proc.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        text = out.read()
    return (time.perf_counter() - t0, usage.ru_utime + usage.ru_stime, text, proc.returncode)


def _confirmed(onnx_path: Path, prop: Path, x: list[float], y: list[float]) -> bool:
    """Does onnxruntime, run here, reproduce Y at X, and does (X, Y) violate the property?"""
    from perf.bench_checker import _confirmed as confirmed
    return confirmed(onnx_path, prop, x, y)


def run_checker(rows) -> list[tuple[float, float, str, bool]]:
    """Per instance: (wall s, CPU s, verdict, right: as expected and any sat replayed)."""
    out = []
    for onnx_name, prop_name, expected in rows:
        onnx_path, prop = ACASXU / "onnx" / onnx_name, ACASXU / "vnnlib" / prop_name
        wall, cpu, text, rc = _process([sys.executable, "-m", "checker", "verify",
                                        str(onnx_path), str(prop), "--timeout", str(TIMEOUT_S),
                                        "--json"], TIMEOUT_S)
        try:
            obj = json.loads(text.strip().splitlines()[-1])
            verdict = obj["result"]
        except (IndexError, ValueError, KeyError):
            obj, verdict = {}, f"none (rc {rc})"
        ok = verdict == expected and (verdict != "sat" or _confirmed(
            onnx_path, prop, obj["counterexample"]["X"], obj["counterexample"]["Y"]))
        out.append((wall, cpu, verdict, ok))
    return out


def run_marabou(rows) -> list[tuple[float, float, str, bool]] | str:
    """Marabou's (wall s, CPU s, verdict, right) per instance, or why it was not run."""
    probe = subprocess.run([sys.executable, "-c", "import maraboupy.Marabou"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        return ("maraboupy does not import in this venv (install it with `pip install -r "
                "requirements-bench.lock`)")
    out = []
    for onnx_name, prop_name, expected in rows:
        wall, cpu, text, rc = _process([sys.executable, "-m", "perf.marabou_runner",
                                        str(ACASXU / "onnx" / onnx_name),
                                        str(ACASXU / "vnnlib" / prop_name), str(TIMEOUT_S)],
                                       TIMEOUT_S)
        verdict = text.strip().splitlines()[-1] if text.strip() else f"none (rc {rc})"
        out.append((wall, cpu, verdict, verdict == expected))
    return out


def _cell(r: tuple[float, float, str, bool]) -> str:
    wrong = "" if r[3] else " (WRONG)" if r[2] in ("sat", "unsat") else ""
    return f"{r[2]}{wrong} {r[0]:.1f} / {r[1]:.1f}"


def _totals(name: str, runs) -> str:
    walls, cpus = [r[0] for r in runs], [r[1] for r in runs]
    solved = sum(r[2] in ("sat", "unsat") for r in runs)
    wrong = sum(r[2] in ("sat", "unsat") and not r[3] for r in runs)
    return (f"| {name} | {solved}/{len(runs)} | {wrong} | {sum(walls):.1f} | {sum(cpus):.1f} | "
            f"{statistics.median(walls):.2f} | {max(walls):.1f} |")


SHOWN = 3       # per-instance rows kept in BENCHMARKS.md (which holds today's figures only)


def _shown(ours) -> list[int]:
    """Row indices to print: the checker's SHOWN slowest, and every one it did not get right."""
    slow = sorted(range(len(ours)), key=lambda k: -ours[k][0])[:SHOWN]
    off = [k for k, r in enumerate(ours) if r[2] not in ("sat", "unsat") or not r[3]]
    return sorted(set(slow) | set(off))


def run(limit: int | None = None) -> str:
    """Markdown section: per-instance verdicts and times of the checker and Marabou."""
    if not ACASXU.exists():
        return "## acasxu\n\nskipped: ../shared/acasxu_dev is not present.\n"
    limit = limit or int(os.environ.get("BENCH_ACASXU_LIMIT", "0")) or None
    rows = instances(limit)
    ours = run_checker(rows)
    theirs = run_marabou(rows)
    lines = [f"## acasxu: ACAS Xu sample (VNN-COMP acasxu_2023), {len(rows)} instances", ""]
    if limit:
        lines += [f"**Smoke run on the first {len(rows)} instances only, not the benchmark.**", ""]
    lines += ["One process per instance, sequential, timeout 116 s; each cell is the verdict, "
              "then wall s / CPU s of the whole process tree (start-up and reading included); "
              f"per instance the checker's {SHOWN} slowest and any it got wrong or left "
              "unsolved.", "",
              "| instance | expected | checker | Marabou |", "|---|---|---|---|"]
    for k in _shown(ours):
        o, v, e = rows[k]
        peer = _cell(theirs[k]) if isinstance(theirs, list) else "-"
        lines.append(f"| {o.replace('ACASXU_run2a_', '').replace('_batch_2000.onnx', '')} "
                     f"{v.replace('.vnnlib', '')} | {e} | {_cell(ours[k])} | {peer} |")
    lines += ["", "| tool | solved | wrong | total wall s | total CPU s | median wall s | "
              "max wall s |", "|---|---|---|---|---|---|---|",
              _totals("checker", ours)]
    if isinstance(theirs, list):
        lines.append(_totals("Marabou (maraboupy)", theirs))
    else:
        lines += ["", f"Marabou: not run: {theirs}."]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
