"""Are two runs' summaries the same? `python -m nncs.summary_diff A B` (exit 0 same, 1 not, 2 bad input).

A and B are run folders (their ``reach summary --json`` is computed) or saved summary JSON
files. Every field is compared exactly (floats too: the analysis is deterministic, each cell's
random stream is seeded by the cell), except the ones that cannot be equal between two runs of
the same inputs: ``run`` (the folder's own path) and ``cell_seconds`` (wall-clock time spent on
the cells). Used to show that a change of the code left ``make run``'s results as they were.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

__all__ = ["IGNORED", "differences", "load_summary", "main"]

IGNORED = frozenset({"run", "cell_seconds"})


def load_summary(path: str) -> dict[str, Any]:
    """The summary of run folder ``path`` (or the summary JSON saved at ``path``)."""
    if os.path.isdir(path):
        from reach.results.summary import run_summary
        return json.loads(json.dumps(run_summary(path)))    # the JSON `reach summary` prints
    with open(path, encoding="utf-8") as f:
        return json.load(f)


def differences(a: Any, b: Any, where: str = "") -> list[str]:
    """One line per field that differs between ``a`` and ``b`` (``IGNORED`` keys skipped)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for key in sorted(set(a) | set(b)):
            if key in IGNORED:
                continue
            name = f"{where}.{key}" if where else key
            if key not in a or key not in b:
                out.append(f"{name}: only in {'B' if key not in a else 'A'}")
            else:
                out.extend(differences(a[key], b[key], name))
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{where}[{i}]")]
    return [] if a == b and type(a) is type(b) else [f"{where}: {a!r} != {b!r}"]


def main(argv: list[str] | None = None) -> int:
    """Print the fields that differ; exit 0 when none do, 1 otherwise."""
    ap = argparse.ArgumentParser(prog="python -m nncs.summary_diff", description=__doc__.split(
        "\n")[0])
    ap.add_argument("a", metavar="A", help="run folder or summary JSON")
    ap.add_argument("b", metavar="B", help="run folder or summary JSON")
    args = ap.parse_args(argv)
    for path in (args.a, args.b):
        if not os.path.exists(path):
            print(f"python -m nncs.summary_diff: {path}: no such run folder or summary JSON "
                  "(give a run folder, or save one with `reach summary RUN --json > F`)",
                  file=sys.stderr)
            return 2
    diff = differences(load_summary(args.a), load_summary(args.b))
    for line in diff:
        print(line)
    print(f"{len(diff)} fields differ (ignored: {', '.join(sorted(IGNORED))})" if diff else
          f"summaries identical (ignored: {', '.join(sorted(IGNORED))})")
    return 1 if diff else 0


if __name__ == "__main__":
    sys.exit(main())
