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
