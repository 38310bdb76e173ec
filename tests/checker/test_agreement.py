"""Branch and bound, MILP and exact enumeration / dense grids agree on random ReLU networks.

Over 200 random networks (one hidden layer: exact enumeration of activation patterns by LP;
two hidden layers: dense grid on 1-2 inputs) with random joint (X, Y) properties:
* an 'unsat' (HOLDS) is never contradicted by the exact minimum or a grid point;
* every counterexample reproduces in onnxruntime and lies in the box;
* where the exact minimum is further from 0 than twice the verifier's float32 margin (and 1e-6),
  a violation is found / the property proved (the whole-box MILP, whose proofs keep 1e-4 of
  solver slack, from 1e-3 on); where the grid minimum is below -1e-3 (the grid's resolution),
  both methods find a violation.
"""
from __future__ import annotations

import numpy as np
import pytest

from checker.bab import row_margins
from checker.bounds import crown_pre
from checker.confirm import run_onnx
from checker.falsify import stack_rows
from checker.milp import solve_disjunct
from checker.options import VerifyOptions
from checker.spec import Verdict
from checker.verify import verify
from tests.checker.exact import exact_disjunct_min
from tests.checker.nets import grid_min_margin, random_case

OPTS = VerifyOptions(timeout_s=30.0, falsify_samples=64, pgd_steps=10, pgd_restarts=4)
# the grid test's margin: a grid this dense misses a network's minimum by up to ~1e-3
CLEAR = 1e-3


def _exact_clear(net, query) -> float:
    """How far from 0 an exact minimum must be for a verdict to be owed: twice the float32
    margin the verifier must keep on the whole box (below it, 'unknown' is the honest answer),
    and at least 1e-6 (tests/checker/test_verdict_exact.py is the ±1e-6 test)."""
    ax, ay, _, _ = stack_rows(query)
    box = query.input_box
    bnd = crown_pre(net, box[None, :, 0], box[None, :, 1])
    return max(1e-6, 2.0 * float(row_margins(net, bnd, ax, ay, OPTS.float_safety).max()))


def _check_cex(net, query, cex):
    x, y = cex
    assert np.all(x >= query.input_box[:, 0]) and np.all(x <= query.input_box[:, 1])
    y_ort = run_onnx(net, x[None])[0]
    assert np.array_equal(y_ort, y)
    assert query.violated_at(x[None], y_ort[None])[0]


def _milp_verdict(net, query):
    """HOLDS / VIOLATED / UNKNOWN from one whole-box MILP per disjunct."""
    box = query.input_box
    statuses = []
    for k in range(len(query.disjuncts)):
        s, cex = solve_disjunct(net, query, box[:, 0], box[:, 1], k, OPTS, 20.0, isolate=False)
        if s == "violated":
            _check_cex(net, query, cex)
            return Verdict.VIOLATED
        statuses.append(s)
    return Verdict.HOLDS if all(s == "holds" for s in statuses) else Verdict.UNKNOWN


@pytest.mark.solver
@pytest.mark.parametrize("block", range(4))
def test_one_layer_nets_agree_with_exact_enumeration(tmp_path, block):
    for seed in range(block * 20, block * 20 + 20):
        net, spec = random_case(tmp_path, seed, n_in=2, widths=(5,), n_out=2)
        q = spec.queries[0]
        exact = min(exact_disjunct_min(net, q, k) for k in range(len(q.disjuncts)))
        clear = _exact_clear(net, q)
        res = verify(net, spec, OPTS)
        milp = _milp_verdict(net, q)
        for engine, verdict in (("bab", res.verdict), ("milp", milp)):
            if verdict == Verdict.HOLDS:
                assert exact > 0.0, (seed, exact)
            if exact < -clear:
                assert verdict == Verdict.VIOLATED, (seed, engine, exact, verdict)
            # the MILP's proofs keep 1e-4 (relative) of solver slack: owed from 1e-3 on
            if exact > (clear if engine == "bab" else max(clear, CLEAR)):
                assert verdict == Verdict.HOLDS, (seed, engine, exact, verdict)
        if res.verdict == Verdict.VIOLATED:
            _check_cex(net, q, res.counterexample)


@pytest.mark.solver
@pytest.mark.parametrize("block", range(6))
def test_two_layer_nets_agree_with_grid_and_milp(tmp_path, block):
    for seed in range(1000 + block * 20, 1000 + block * 20 + 20):
        n_in = 1 + seed % 2
        net, spec = random_case(tmp_path, seed, n_in=n_in, widths=(6, 5), n_out=2)
        q = spec.queries[0]
        grid = grid_min_margin(net, q, 4001 if n_in == 1 else 201)
        res = verify(net, spec, OPTS)
        milp = _milp_verdict(net, q)
        for verdict in (res.verdict, milp):
            if verdict == Verdict.HOLDS:
                assert grid > 0.0, (seed, grid)        # never contradicted by sampling
            if grid < -CLEAR:
                assert verdict == Verdict.VIOLATED, (seed, grid, verdict)
        if abs(grid) > CLEAR:
            assert res.verdict == milp, (seed, grid, res.verdict, milp)
        if res.verdict == Verdict.VIOLATED:
            _check_cex(net, q, res.counterexample)
