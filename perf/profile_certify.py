"""Where `reach certify` spends its time: one cProfile per stage, on the slice of the paper grid.

    python -m perf.profile_certify [--grid 32x32] [--network ONNX] [--out profile.md]
                                   [--keep RUN]

Runs ``reach.certify.workflow.certify`` in this process (``workers=1``, so the profiler sees
the work; a pool would hide it in its children) from an empty folder, with the CLI's defaults.
Each stage function of the workflow gets its own profiler (a stage called from inside another
counts for the outer one), so the table gives per stage: wall and CPU seconds, its share of the
whole, the time inside the network's forward passes (``NetworkEvaluator.__call__``,
cumulative), and its costliest functions by own time. The last table is the whole run's top
functions. cProfile's per-call overhead inflates Python-heavy code, so shares, not seconds,
are the figure to read; the wall and CPU columns are measured outside the profiler's hooks.
A profile stopped early (Ctrl-C, SIGTERM) still reports the stages it ran. The first line
also gives the run's certified P1 and P2 (``reach summary``), so a speedup that changes the
samples shows what it does to the answer.
"""
from __future__ import annotations

import argparse
import cProfile
import functools
import os
import pstats
import signal
import tempfile
import time
from pathlib import Path

from perf.bench_certify_slice import PAPER_ONNX

# The workflow's stage functions, called by module-level name from ``certify``.
STAGES = ("_analysis_stage", "_falsify_first", "_bounds_stage", "_loose_stage",
          "_from_bounds_stage", "_refine_stage", "_checker_stage", "_sharpen_stage",
          "_tighten_stage", "_record_proofs", "_sampled_data_stages")
FORWARD = ("network_eval.py", "__call__")          # NetworkEvaluator.__call__


class StageProfiles:
    """One cProfile.Profile per stage name, accumulated over the stage's calls."""

    def __init__(self) -> None:
        self.profiles: dict[str, cProfile.Profile] = {}
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._depth = 0

    def wrap(self, name: str, fn):
        @functools.wraps(fn)
        def staged(*args, **kwargs):
            if self._depth:                     # nested: counted by the outer stage
                return fn(*args, **kwargs)
            prof = self.profiles.setdefault(name, cProfile.Profile())
            self._depth += 1
            w0, c0 = time.perf_counter(), time.process_time()
            prof.enable()
            try:
                return fn(*args, **kwargs)
            finally:
                prof.disable()
                self.wall[name] = self.wall.get(name, 0.0) + time.perf_counter() - w0
                self.cpu[name] = self.cpu.get(name, 0.0) + time.process_time() - c0
                self._depth -= 1
        return staged


def _label(key: tuple) -> str:
    path, line, name = key
    if path == "~":
        return name
    parts = Path(path).parts
    short = "/".join(parts[-2:]) if "site-packages" not in parts else \
        "/".join(parts[parts.index("site-packages") + 1:][:1] + parts[-1:])
    return f"{short}:{line}({name})"


def _forward_seconds(stats: pstats.Stats) -> float:
    return sum(v[3] for k, v in stats.stats.items()
               if k[0].endswith(FORWARD[0]) and k[2] == FORWARD[1])


def _top(stats: pstats.Stats, n: int) -> list[tuple[str, float, int]]:
    rows = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:n]
    return [(_label(k), v[2], v[0]) for k, v in rows]


def _answer(run_dir: str) -> str:
    """The run's certified P1 and P2 in words (``reach summary``'s figures)."""
    from reach.results.summary import run_summary
    from reach.store.run_store import STORE_FILE

    if not os.path.isfile(os.path.join(run_dir, STORE_FILE)):
        return "no run store yet"
    c = run_summary(run_dir).get("certified") or {}
    p1 = (c.get("p1") or {}).get("safe_percent")
    p2 = (c.get("p2") or {}).get("converged_step")
    return (f"certified P1 {'n/a' if p1 is None else f'{p1:.2f} %'}, "
            f"P2 converging at step {p2}, {c.get('certified_cells')} cells certified")


def report(sp: StageProfiles, total_wall: float, total_cpu: float, n_top: int = 15,
           answer: str = "") -> str:
    """Markdown: the per-stage table, then the whole run's top functions by own time."""
    lines = [f"certify: {total_wall:.0f} s wall, {total_cpu:.0f} s CPU of this process "
             f"(load average at end {os.getloadavg()[0]:.1f}){'; ' + answer if answer else ''}",
             "",
             "| stage | wall s | CPU s | share of wall | forward passes | top own-time functions |",
             "|---|---|---|---|---|---|"]
    merged = None
    for name, prof in sorted(sp.profiles.items(), key=lambda kv: -sp.wall[kv[0]]):
        st = pstats.Stats(prof)
        prof_total = st.total_tt or 1e-9
        fwd = _forward_seconds(st)
        top = "; ".join(f"{lab} {t / prof_total:.0%}" for lab, t, _ in _top(st, 3))
        lines.append(f"| {name.strip('_')} | {sp.wall[name]:.1f} | {sp.cpu[name]:.1f} | "
                     f"{sp.wall[name] / total_wall:.0%} | {fwd / prof_total:.0%} | {top} |")
        merged = st if merged is None else merged.add(prof)
    rest = total_wall - sum(sp.wall.values())
    lines.append(f"| (outside the stages) | {rest:.1f} | | {rest / total_wall:.0%} | | |")
    if merged is not None:
        whole = merged.total_tt or 1e-9
        lines += ["", f"Whole run, top {n_top} by own time (profiled seconds, share, calls):", "",
                  "| function | own s | share | calls |", "|---|---|---|---|"]
        lines += [f"| {lab} | {t:.1f} | {t / whole:.1%} | {c} |"
                  for lab, t, c in _top(merged, n_top)]
    return "\n".join(lines) + "\n"


def profile_certify(run_dir: str, network: str, grid: tuple[int, int],
                    dump: str | None = None) -> str:
    """Certify ``grid`` cells of ``network`` into ``run_dir`` under the stage profilers."""
    from reach.certify import workflow
    from reach.certify.workflow import CertifyOptions, CertifyRequest

    sp = StageProfiles()
    originals = {name: getattr(workflow, name) for name in STAGES if hasattr(workflow, name)}
    for name, fn in originals.items():
        setattr(workflow, name, sp.wrap(name, fn))
    try:
        req = CertifyRequest(run_dir=run_dir, network_path=network, grid_shape=grid,
                             workers=1, progress=False)
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            workflow.certify(req, options=CertifyOptions())
            stopped = ""
        except KeyboardInterrupt:        # Ctrl-C / SIGTERM: report the stages run so far
            stopped = "stopped early, in the last stage of the table; "
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    finally:
        for name, fn in originals.items():
            setattr(workflow, name, fn)
    if dump:
        for name, prof in sp.profiles.items():
            prof.dump_stats(f"{dump}.{name.strip('_')}.prof")
    return report(sp, wall, cpu, answer=stopped + _answer(run_dir))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", default="32x32", help="cells per state (default 32x32)")
    ap.add_argument("--network", default=str(PAPER_ONNX), help="controller ONNX (default: "
                    "the paper's AllInOne.onnx in ../shared)")
    ap.add_argument("--out", default=None, help="also write the tables to this file")
    ap.add_argument("--dump", default=None, help="prefix for the per-stage .prof files "
                    "(snakeviz / pstats)")
    ap.add_argument("--keep", default=None, metavar="RUN", help="certify into this (new) "
                    "folder and keep it, e.g. for `reach summary` (default: a temporary one)")
    args = ap.parse_args(argv)
    grid = tuple(int(v) for v in args.grid.lower().split("x"))
    # a stopped profile (SIGTERM as Ctrl-C) still reports the stages it ran
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    if args.keep:
        text = profile_certify(args.keep, args.network, grid, args.dump)
    else:
        with tempfile.TemporaryDirectory() as tmp:
            text = profile_certify(os.path.join(tmp, "cert"), args.network, grid, args.dump)
    print(text, end="")
    if args.out:
        Path(args.out).write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
