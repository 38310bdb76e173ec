"""Verifier engine speed in one process: verify() on the 60 linearizenn instances and on the
paper's conformance cells over gamma.

Unlike ``bench_checker`` (whole processes through run_instance.sh), this calls
``checker.verify.verify`` directly on parsed specs, so the figures are the engine's own time:
wall and CPU seconds per instance (CPU time is less disturbed by other load on a shared
machine), boxes bounded and leaf MILPs. Networks are loaded once per file (not timed). The
conformance part checks the paper's sampled U of each cell in ``paper_cells.json`` on its gamma
box (both sides, one verify() each, with a per-side timeout).
Environment: OPENBLAS_NUM_THREADS=1 is recommended (numpy's BLAS threads thrash on small
products when the cores are shared); the value in effect is printed with the figures.
"""
from __future__ import annotations

import csv
import json
import os
import statistics
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared"
LINEARIZENN = SHARED / "vnncomp2024" / "linearizenn"
SCALE = np.array([1.0, 1.0, 6.36615, 17.247995])      # x_net = [z1, z2, p / 6.36615, theta / 17.25]


def _linearizenn(options) -> tuple[list[str], dict]:
    from checker.io.onnx_graph import load_network
    from checker.io.vnnlib import read_vnnlib
    from checker.verify import verify

    expected = {r["vnnlib"]: r["expected"] for r in
                csv.DictReader(open(LINEARIZENN / "expected_results.csv"))}
    nets, rows, walls, cpus, right = {}, [], [], [], 0
    for onnx_rel, vnnlib_rel, _ in csv.reader(open(LINEARIZENN / "instances.csv")):
        if onnx_rel not in nets:
            nets[onnx_rel] = load_network(str(LINEARIZENN / onnx_rel))
        spec = read_vnnlib(str(LINEARIZENN / vnnlib_rel))
        t0, c0 = time.perf_counter(), time.process_time()
        res = verify(nets[onnx_rel], spec, options)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        name = Path(vnnlib_rel).name
        ok = res.verdict.value == expected[name]
        right += ok
        walls.append(wall)
        cpus.append(cpu)
        rows.append(f"| {name} | {res.verdict.value} | {'yes' if ok else 'NO'} | {wall:.2f} | "
                    f"{cpu:.2f} | {res.stats['boxes']} | {res.stats['leaf_calls']} |")
    summary = {"right": right, "n": len(rows), "wall": sum(walls), "cpu": sum(cpus),
               "median_wall": statistics.median(walls), "max_wall": max(walls)}
    return rows, summary


def _sampled_extremes(net, q, rng) -> tuple[float, float]:
    """Smallest and largest residual N(x) - (a.x + b) found over the box: 200k uniform samples,
    then 200 sign-gradient steps from the 64 most extreme (a falsifier's view of how tight each
    side of U is: U_lb - min and max - U_ub; not a bound)."""
    from checker.falsify import _vjp

    lo, hi = q.input_box[:, 0], q.input_box[:, 1]
    out = []
    for sgn in (1.0, -1.0):
        x = lo + rng.random((200_000, len(lo))) * (hi - lo)
        r = sgn * q.residual(x, net.evaluate(x))
        best = float(r.min())
        cur = x[np.argsort(r)[:64]]
        for t in range(200):
            vals = net.evaluate_all(cur)
            v = np.zeros((len(cur), net.n_outputs))
            v[:, q.output] = 1.0
            g = sgn * (_vjp(net, vals, v) - q.slope)
            cur = np.clip(cur - (hi - lo) * (0.05 * (1 - t / 200) + 0.001) * np.sign(g), lo, hi)
            best = min(best, float((sgn * q.residual(cur, net.evaluate(cur))).min()))
        out.append(sgn * best)
    return out[0], out[1]


def paper_queries() -> list[tuple[str, object]]:
    """(cell key, ConformanceQuery with the paper's sampled U) for each cell of paper_cells.json."""
    from checker.conformance import ConformanceQuery, slope_in_network_units

    out = []
    for key, c in json.loads((SHARED / "taxinet" / "paper_cells.json").read_text()).items():
        box = np.array([[-0.8, 0.8], [-0.8, 0.8], np.array(c["gamma_p_m"]) / SCALE[2],
                        np.array(c["gamma_theta_deg"]) / SCALE[3]])
        slope = slope_in_network_units([0.0, 0.0] + list(c["slope_deg_per_m_and_deg_per_deg"]),
                                       SCALE)
        out.append((key, ConformanceQuery(box, slope, c["intercept_deg"], tuple(c["U_deg"]))))
    return out


def _cells(options) -> list[str]:
    from checker.conformance import check
    from checker.io.onnx_graph import load_network

    net = load_network(str(SHARED / "taxinet" / "AllInOne.onnx"))
    rng = np.random.default_rng(1)
    out = []
    for key, q in paper_queries():
        c0 = sum(os.times()[:4])             # CPU of this process and its (MILP) children
        res = check(net, q, options)
        cpu = sum(os.times()[:4]) - c0
        rmin, rmax = _sampled_extremes(net, q, rng)
        lo_u, hi_u = q.residual_bounds
        cells = []
        for side, slack in (("lower", rmin - lo_u), ("upper", hi_u - rmax)):
            r = res.sides[side]
            resid = res.residual_at_counterexample(q, side)
            extra = f", residual {resid:.3f}" if resid is not None else ""
            cells.append(f"{r.verdict.value} ({r.seconds:.1f} s{extra}) | {slack:+.4f}")
        out.append(f"| {key} | [{lo_u:.3f}, {hi_u:.3f}] | {cells[0]} | {cells[1]} | "
                   f"{cpu:.1f} |")
    return out


def _slowest_and_wrong(rows: list[str], n: int = 5) -> list[str]:
    """The table rows of the ``n`` slowest instances and of every wrong one, in their order
    (the totals above the table cover all of them)."""
    wall = lambda row: float(row.split("|")[4])          # noqa: E731
    slow = set(sorted(rows, key=wall, reverse=True)[:n])
    return [r for r in rows if r in slow or r.split("|")[3].strip() != "yes"]


def run() -> str:
    """Markdown section with both tables."""
    from checker.options import VerifyOptions

    if not LINEARIZENN.exists():
        return "## checker engine\n\nskipped: ../shared/vnncomp2024/linearizenn not present\n"
    rows, s = _linearizenn(VerifyOptions(timeout_s=120.0))
    text = [
        "## checker engine (verify() in one process)",
        "",
        f"OPENBLAS_NUM_THREADS={os.environ.get('OPENBLAS_NUM_THREADS', 'unset')}. "
        f"linearizenn: **{s['right']}/{s['n']} right**, total wall {s['wall']:.1f} s "
        f"(CPU {s['cpu']:.1f} s), median {s['median_wall']:.2f} s, max {s['max_wall']:.2f} s "
        "(network loading and VNN-LIB parsing not included; process start-up is measured by "
        "`bench_checker`).",
        "",
        "| instance (the 5 slowest, and any wrong) | verdict | right | wall s | CPU s | boxes | "
        "leaf MILPs |",
        "|---|---|---|---|---|---|---|",
        *_slowest_and_wrong(rows),
    ]
    side_s = float(os.environ.get("CHECKER_BENCH_SIDE_TIMEOUT", "60"))
    if (SHARED / "taxinet" / "paper_cells.json").exists():
        text += ["", f"Paper cells, sampled U checked over gamma (timeout {side_s:g} s per side, "
                 "`CHECKER_BENCH_SIDE_TIMEOUT`). Slack = "
                 "how far the most extreme residual that sampling + gradient steps found lies "
                 "inside U (negative: U is broken there; small: a tight side):", "",
                 "| cell | U (deg) | lower side | lower slack | upper side | upper slack | "
                 "CPU s (both) |", "|---|---|---|---|---|---|---|",
                 *_cells(VerifyOptions(timeout_s=side_s))]
    return "\n".join(text) + "\n"


if __name__ == "__main__":
    print(run())
