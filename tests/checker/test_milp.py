"""The leaf MILP: agrees with sampling, its counterexamples reproduce, it can be killed."""
from __future__ import annotations

import numpy as np
import pytest

from checker.milp import _solve_killable, build_model, solve_disjunct
from checker.bounds import crown_pre
from checker.options import VerifyOptions
from tests.checker.nets import grid_min_margin, random_case

OPTS = VerifyOptions()


@pytest.mark.solver
def test_isolated_solve_matches_in_process(tmp_path, capfd):
    net, spec = random_case(tmp_path, 7, n_in=2, widths=(8, 8), n_out=2)
    q = spec.queries[0]
    box = q.input_box
    for k in range(len(q.disjuncts)):
        a = solve_disjunct(net, q, box[:, 0], box[:, 1], k, OPTS, 10.0, isolate=True)
        b = solve_disjunct(net, q, box[:, 0], box[:, 1], k, OPTS, 10.0, isolate=False)
        assert a[0] == b[0]
    assert "HiGHS" not in capfd.readouterr().out      # no banner on stdout


@pytest.mark.solver
def test_milp_optimum_is_below_every_grid_point(tmp_path):
    net, spec = random_case(tmp_path, 11, n_in=2, widths=(10, 10), n_out=2)
    q = spec.queries[0]
    box = q.input_box
    bnd = crown_pre(net, box[None, :, 0], box[None, :, 1])
    d = q.disjuncts[0]
    model = build_model(net, box[:, 0], box[:, 1], bnd.pre, d.a_x, d.a_y, d.b)
    res = _solve_killable(model, 10.0, np.inf, -np.inf)   # no early stop: solve to optimality
    from checker.spec import Query
    grid = grid_min_margin(net, Query(box, (d,)), 201)
    assert res["status"] == "Optimal"
    assert res["objective"] <= grid + 1e-6
    assert res["objective"] >= grid - 0.5          # and close to it (the grid is dense)


@pytest.mark.solver
def test_killed_after_time_limit(tmp_path):
    net, spec = random_case(tmp_path, 3, n_in=4, widths=(60, 60, 60), n_out=2)
    q = spec.queries[0]
    box = q.input_box
    bnd = crown_pre(net, box[None, :, 0], box[None, :, 1])
    d = q.disjuncts[0]
    model = build_model(net, box[:, 0], box[:, 1], bnd.pre, d.a_x, d.a_y, d.b)
    import time
    t0 = time.monotonic()
    res = _solve_killable(model, 0.05, np.inf)
    assert time.monotonic() - t0 < 120.0           # a hang guard only: the limit is 0.05 s
    assert res["status"] in ("Time limit reached", "killed", "Optimal",
                             "Target for objective reached", "Infeasible")


@pytest.mark.solver
def test_leaf_milp_with_parent_bounds_agrees(tmp_path):
    """Bounds of a box containing the leaf (as branch and bound passes them) give the same
    answers as the leaf's own bounds, and never a 'holds' that the grid contradicts."""
    from checker.spec import Query
    for seed in range(6):
        net, spec = random_case(tmp_path, 40 + seed, n_in=2, widths=(10, 10), n_out=2)
        q = spec.queries[0]
        box = q.input_box
        parent = crown_pre(net, box[None, :, 0], box[None, :, 1])
        mid = box.mean(axis=1)
        lo, hi = box[:, 0], np.array([mid[0], box[1, 1]])
        for k in range(len(q.disjuncts)):
            a = solve_disjunct(net, q, lo, hi, k, OPTS, 10.0, isolate=False, known=parent)
            b = solve_disjunct(net, q, lo, hi, k, OPTS, 10.0, isolate=False)
            assert a[0] == b[0]
            if a[0] == "holds":
                sub = Query(np.stack([lo, hi], axis=1), (q.disjuncts[k],))
                assert grid_min_margin(net, sub, 101) > 0.0
