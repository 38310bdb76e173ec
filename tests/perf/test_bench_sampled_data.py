"""The sampled-data bench's section on a made-up measurement (no timing asserted)."""
from __future__ import annotations

from perf.bench_sampled_data import section


def test_the_section_gives_the_period_range_against_the_infinite_certify():
    m = {"grid": "16x16", "periods": "0.01,0.05",
         "infinite": {"wall": 100.0, "cpu": 150.0, "stages": [{"name": "analysis",
                                                               "seconds": 40.0}]},
         "rerun": {"wall": 5.0, "cpu": 4.0},
         "sweep": {"wall": 25.0, "cpu": 19.0,
                   "stages": [{"name": "sampled-data H=0.01,D=0", "seconds": 4.0},
                              {"name": "sampled-data H=0.05,D=0", "seconds": 6.0}],
                   "summary": {"sampled_data": [
                       {"max_period_s": 0.0, "delay_s": 0.0, "p1": {"safe_percent": 50.0},
                        "certified_cells": 10},
                       {"max_period_s": 0.01, "delay_s": 0.0, "p1": {"safe_percent": 40.0},
                        "certified_cells": 9},
                       {"max_period_s": 0.05, "delay_s": 0.0, "p1": {"safe_percent": 30.0},
                        "certified_cells": 8}]}}}
    text = section(m, 2.0)
    assert text.startswith("## sampled data")
    # (25 - 5) / 100 of the wall, (19 - 4) / 150 of the CPU, per period half of it
    assert "**20.0 s wall, 15.0 s CPU**" in text and "**0.20x**" in text and "**0.10x**" in text
    assert "(0.100x per period)" in text
    assert "∞ Hz: P1 50.00 %, 10 cells" in text and "H 0.05 s: P1 30.00 %, 8 cells in 6.0 s" in text
    assert len(text.splitlines()) == 3             # BENCHMARKS.md is kept within 250 lines
