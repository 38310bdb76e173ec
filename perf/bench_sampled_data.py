"""The sampled-data proofs of a period range against the ∞ Hz certify of the same cells.

Three child processes on one run folder, one after the other, in the same command (so the ratio
compares work measured on the same machine at the same load):

1. ``reach certify RUN --grid G --workers 1`` from an empty folder (the embedded default
   network): the ∞ Hz certified answer, every stage;
2. ``reach certify RUN`` again with the same flags: every stage finds its work done (what a
   resumed call costs before any new work: imports, store reads, the hash checks);
3. ``reach certify RUN --max-period H1,H2,...``: the stages compute nothing again, then one
   sampled-data pass per H over the certified cells (``reach.passes.sampled_data``).

The period range's cost is (3) − (2) (wall and user + sys CPU of the child), reported as a ratio
to (1). ``REACH_BENCH_SAMPLED_GRID`` (default 16x16) and ``REACH_BENCH_SAMPLED_PERIODS``
(default 0.01,0.05,0.1,0.2) change the grid and the range; ``--workers 1`` keeps the ratio
independent of the cores free.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile

from perf.bench_certify_slice import _timed_child

GRID = "16x16"
PERIODS = "0.01,0.05,0.1,0.2"


def _certify(run_dir: str, grid: str, extra: list[str]) -> dict:
    cmd = [sys.executable, "-m", "reach.cli.main", "certify", run_dir, "--grid", grid,
           "--workers", "1", "--no-progress", "--json", *extra]
    wall, cpu, out = _timed_child(cmd)
    return {"wall": wall, "cpu": cpu, **json.loads(out)}


def measure(grid: str = GRID, periods: str = PERIODS) -> dict:
    """The three children on one temporary run folder (module docstring)."""
    with tempfile.TemporaryDirectory() as tmp:
        run_dir = os.path.join(tmp, "cert")
        inf = _certify(run_dir, grid, [])
        rerun = _certify(run_dir, grid, [])
        sweep = _certify(run_dir, grid, ["--max-period", periods])
    return {"infinite": inf, "rerun": rerun, "sweep": sweep, "grid": grid, "periods": periods}


def section(m: dict, load: float) -> str:
    """The Markdown section: one paragraph (BENCHMARKS.md stays within 250 lines)."""
    inf, rerun, sweep = m["infinite"], m["rerun"], m["sweep"]
    wall = sweep["wall"] - rerun["wall"]
    cpu = sweep["cpu"] - rerun["cpu"]
    stages = {s["name"]: s for s in sweep["stages"]}
    rows = sweep["summary"].get("sampled_data") or []
    n_h = max(len(rows) - 1, 1)
    analysis = next((s["seconds"] for s in inf["stages"] if s["name"] == "analysis"), None)
    per_h = []
    for r in rows:
        h, d = r["max_period_s"], r["delay_s"]
        st = stages.get(f"sampled-data H={h:g},D={d:g}")
        label = "∞ Hz" if h + d == 0 else f"H {h:g} s"
        secs = "" if st is None else f" in {st['seconds']:.1f} s"
        per_h.append(f"{label}: P1 {r['p1']['safe_percent']:.2f} %, "
                     f"{r['certified_cells']} cells{secs}")
    ana = "n/a" if analysis is None else f"{analysis:.1f} s"
    return "\n".join([
        f"## sampled data (`reach certify --grid {m['grid']} --workers 1 --max-period "
        f"{m['periods']}`, default network)",
        "",
        f"One command, one run folder: the ∞ Hz certify from an empty folder **{inf['wall']:.1f} "
        f"s** wall, {inf['cpu']:.1f} s CPU (user + sys; its analysis stage {ana}); a rerun "
        f"computing nothing {rerun['wall']:.1f} s / {rerun['cpu']:.1f} s; the same call with "
        f"`--max-period` {sweep['wall']:.1f} s / {sweep['cpu']:.1f} s. The {n_h} periods cost "
        f"**{wall:.1f} s wall, {cpu:.1f} s CPU** beyond the rerun: **{wall / inf['wall']:.2f}x** "
        f"the ∞ Hz certify's wall, **{cpu / inf['cpu']:.2f}x** its CPU "
        f"({wall / n_h / inf['wall']:.3f}x per period). " + "; ".join(per_h)
        + f". Load average at start {load:.1f}.",
    ])


def run() -> str:
    """`make bench` entry."""
    load = os.getloadavg()[0]
    m = measure(os.environ.get("REACH_BENCH_SAMPLED_GRID", GRID),
                os.environ.get("REACH_BENCH_SAMPLED_PERIODS", PERIODS))
    return section(m, load)


if __name__ == "__main__":
    print(run())
