"""perf.bench_tiers: the per-tier sample and the separation verdict."""
from __future__ import annotations

from perf.bench_tiers import sample, separation


def _r(tier, kind, checker, marabou):
    return {"tier": tier, "kind": kind, "checker": checker, "marabou": marabou}


def test_sample_takes_each_tier_and_verdict():
    insts = [{"tier": t, "kind": k, "n": n} for n, (t, k) in enumerate(
        [("hard", "unsat")] * 3 + [("easy", "sat")] * 2 + [("medium", "unsat")])]
    got = sample(insts, 2)
    assert [(i["tier"], i["kind"]) for i in got] == [("easy", "sat")] * 2 + \
        [("medium", "unsat")] + [("hard", "unsat")] * 2


def test_separation_by_solved_count_by_time_and_none():
    res = [_r("hard", "unsat", (50.0, "unsat", True), (120.0, "timeout", False)),
           _r("hard", "unsat", (70.0, "unsat", True), (80.0, "unsat", True)),
           _r("easy", "unsat", (1.0, "unsat", True), (10.0, "unsat", True)),
           _r("medium", "sat", (9.0, "sat", True), (10.0, "sat", True))]
    sep = separation(res)
    assert sep["hard"].startswith("separates: checker solves 2/2")
    assert sep["easy"].startswith("separates by time: checker")
    assert sep["medium"].startswith("does not separate")
    assert separation([_r("easy", "sat", (1.0, "sat", True), None)]) == {}
