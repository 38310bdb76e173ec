"""`perf.run_all --only NAME` replaces that section and keeps the others."""
from __future__ import annotations

from perf.run_all import merge_sections


def test_only_replaces_its_section_and_keeps_the_rest():
    existing = "# Benchmarks\n\nintro\n\n## a\n\nold a\n\n## b (x)\n\nold b\nmore b\n\n## c\n\nc\n"
    out = merge_sections(existing, ["## b (x)\n\nnew b\n", "## d\n\nnew d\n"])
    assert "old b" not in out and "more b" not in out and "new b" in out
    assert out.index("## a") < out.index("## b (x)") < out.index("## c") < out.index("## d")
    assert "old a" in out and "\nc\n" in out and "intro" in out
    assert merge_sections(out, ["## b (x)\n\nnew b\n"]) == out          # idempotent


def test_the_checker_table_keeps_the_slowest_and_every_wrong_instance():
    from perf.bench_checker_engine import _slowest_and_wrong
    rows = [f"| p{i} | unsat | {'NO' if i == 0 else 'yes'} | {w:.2f} | 0.1 | 1 | 0 |"
            for i, w in enumerate([0.01, 0.9, 0.2, 0.8, 0.3, 0.7, 0.4, 0.6])]
    kept = [r.split("|")[1].strip() for r in _slowest_and_wrong(rows, n=3)]
    assert kept == ["p0", "p1", "p3", "p5"]          # the wrong one, then the 3 slowest, in order


def test_benchmarks_md_holds_todays_figures_only():
    # the dated notes live in the history file; the figures a reader looks for stay findable
    from pathlib import Path

    from perf.run_all import HISTORY
    root = Path(__file__).resolve().parents[2]
    text = (root / "BENCHMARKS.md").read_text()
    assert len(text.splitlines()) <= 250
    assert HISTORY in text and (root / HISTORY).exists()
    assert "measured outside `make bench`" not in text
