"""Branch and bound's split rule: boxes shrink in every dimension; both scorings agree."""
from __future__ import annotations

import time

import numpy as np
import pytest

import checker.bab as bab
from checker.options import VerifyOptions
from checker.spec import Verdict
from checker.verify import verify
from tests.checker.nets import grid_min_margin, random_case


@pytest.mark.parametrize("score", ["full", "cheap"])
def test_split_boxes_keep_bounded_aspect_ratio(tmp_path, monkeypatch, score):
    """Every box produced has min relative width >= max relative width / (2 * _ASPECT)."""
    worst = []
    orig = bab._expand

    def spy(net, lo, hi, *rest):
        out = orig(net, lo, hi, *rest)
        if out is None:                   # every child closed by its cheap bound
            return out
        root = rest[-2]                   # (..., root_width, mode)
        rel = (out[1] - out[0]) / root
        worst.append(float((rel.min(axis=1) / rel.max(axis=1)).min()))
        return out

    monkeypatch.setattr(bab, "_expand", spy)
    opts = VerifyOptions(timeout_s=20.0, split_score=score, milp_depth=60, falsify_samples=0,
                         pgd_steps=0)
    for seed in range(6):
        net, spec = random_case(tmp_path, 300 + seed, n_in=4, widths=(16, 16), n_out=1)
        bab.branch_and_bound(net, spec.queries[0], opts, time.monotonic() + 3.0)
    assert worst and min(worst) >= 1.0 / (2.0 * bab._ASPECT) - 1e-12


# seeds 900-909 with both scorings: 4 sat, 6 unsat, each decided in well under a second
SPLIT_SEEDS = range(10)


@pytest.mark.parametrize("seed", SPLIT_SEEDS)
def test_cheap_and_full_scoring_agree_with_grid(tmp_path, seed):
    """Both split scorings decide, and the same way; no 'unsat' against a dense grid."""
    net, spec = random_case(tmp_path, 900 + seed, n_in=2, widths=(12, 12), n_out=2)
    verdicts = {}
    for score in ("full", "cheap"):
        res = verify(net, spec, VerifyOptions(timeout_s=60.0, split_score=score))
        verdicts[score] = res.verdict
    grid = grid_min_margin(net, spec.queries[0], 201)
    for v in verdicts.values():
        assert v in (Verdict.HOLDS, Verdict.VIOLATED), (seed, verdicts)
        if v == Verdict.HOLDS:
            assert grid > 0.0
    assert verdicts["full"] == verdicts["cheap"], (seed, verdicts)


def test_the_scoring_cases_hold_both_verdicts(tmp_path):
    """The cases above are not all of one kind: at least 4 sat and 4 unsat."""
    kinds = [verify(*random_case(tmp_path, 900 + seed, n_in=2, widths=(12, 12), n_out=2),
                    VerifyOptions(timeout_s=60.0)).verdict for seed in SPLIT_SEEDS]
    assert kinds.count(Verdict.VIOLATED) >= 4 and kinds.count(Verdict.HOLDS) >= 4, kinds
