"""`make bench`: run every perf/bench_*.py and write their Markdown sections to one file.

Each bench module exposes ``run() -> str`` and measures whole processes (wall time, peak RSS of
the children) with its baseline in the same command, so ratios are comparable on one machine.
A failing bench is reported in the file, not hidden, and makes the command exit non-zero.
The file holds today's figures only; measurements made by hand, with their dates, go to
``docs/benchmarks-history.md``, which this command never touches.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import importlib
import os
import platform
import sys
import time
import traceback
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
HISTORY = "docs/benchmarks-history.md"    # the dated notes; never written by this command


def _machine() -> str:
    """One line describing where the figures were measured."""
    return (f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, "
            f"measured {_dt.datetime.now(_dt.timezone.utc):%Y-%m-%d %H:%M} UTC")


def merge_sections(existing: str, sections: list[str]) -> str:
    """``existing`` with each section (text from its ``## heading`` line) put in place of the
    section of the same heading, or appended; every other section is kept as it was.

    So ``--only NAME`` re-measures one section without erasing the others."""
    lines = existing.rstrip("\n").split("\n")
    for sec in sections:
        head = sec.split("\n", 1)[0]
        new = sec.rstrip("\n").split("\n")
        if head in lines:
            i = lines.index(head)
            j = next((n for n in range(i + 1, len(lines)) if lines[n].startswith("## ")),
                     len(lines))
            lines[i:j] = new + [""]
        else:
            lines += [""] + new
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the selected benches (all by default) and write the Markdown report atomically."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="BENCHMARKS.md", help="Markdown file to write")
    ap.add_argument("--only", default="", help="comma list of bench names, e.g. checker,vnngen")
    args = ap.parse_args(argv)
    names = sorted(p.stem[len("bench_"):] for p in BENCH_DIR.glob("bench_*.py"))
    if args.only:
        names = [n for n in names if n in set(args.only.split(","))]
    sections, failed = [], []
    for name in names:
        t0 = time.perf_counter()
        print(f"[bench] {name} ...", flush=True)
        try:
            text = importlib.import_module(f"perf.bench_{name}").run()
        except Exception:  # a bench failure is a finding: record it and go on
            failed.append(name)
            text = f"## {name}\n\nFAILED:\n\n```\n{traceback.format_exc()}```\n"
        sections.append(text.rstrip() + f"\n\n_(bench `{name}` took {time.perf_counter() - t0:.0f} s)_\n")
    out = Path(args.out)
    if args.only and out.exists():      # one section re-measured: keep the others
        body = merge_sections(out.read_text(), sections)
    else:
        body = (f"# Benchmarks: today's figures\n\nWritten by `make bench` ({_machine()}); one "
                f"section: `python -m perf.run_all --only NAME` (merged into the file). Dated "
                f"measurements made outside `make bench`: [{HISTORY}]({HISTORY}).\n\n"
                + "\n".join(sections))
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(body)
    os.replace(tmp, out)
    print(f"[bench] wrote {out}" + (f"; FAILED: {', '.join(failed)}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
