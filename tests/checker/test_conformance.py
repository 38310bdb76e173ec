"""Conformance queries: the side specs mean what they say, and rebloat ends at a verified U."""
from __future__ import annotations

import json

import numpy as np
import pytest

from checker.conformance import (ConformanceQuery, check, rebloat, side_spec,
                                 slope_in_network_units)
from checker.errors import InputError
from checker.io.onnx_graph import load_network
from checker.options import VerifyOptions
from checker.spec import Verdict
from checker.verify import verify
from tests.checker.nets import random_case
from tests.conftest import SHARED


def _query(net, rng, shrink):
    box = np.array([[-0.5, 0.5], [0.0, 0.8]])
    slope = rng.normal(size=2)
    x = box[:, 0] + rng.random((4000, 2)) * np.ptp(box, 1)
    r = net.evaluate(x)[:, 0] - x @ slope - 0.3
    mid, half = 0.5 * (r.min() + r.max()), 0.5 * (r.max() - r.min())
    return ConformanceQuery(box, slope, 0.3, (mid - shrink * half, mid + shrink * half)), x, r


def test_side_specs_match_the_residual(tmp_path):
    net, _ = random_case(tmp_path, 21, widths=(8, 8))
    q, x, r = _query(net, np.random.default_rng(0), 0.5)
    y = net.evaluate(x)
    lo, hi = q.residual_bounds
    assert np.array_equal(side_spec(q, 2, "lower").queries[0].violated_at(x, y), r <= lo)
    assert np.array_equal(side_spec(q, 2, "upper").queries[0].violated_at(x, y), r >= hi)


@pytest.mark.solver
def test_rebloat_reaches_a_verified_u(tmp_path):
    net, _ = random_case(tmp_path, 22, widths=(8, 8))
    q, x, r = _query(net, np.random.default_rng(1), 0.6)
    opts = VerifyOptions(timeout_s=30)
    assert check(net, q, opts).verdict == Verdict.VIOLATED
    out = rebloat(net, q, opts)
    assert out.verified and len(out.history) >= 2
    lo, hi = out.residual_bounds
    assert lo < r.min() and hi > r.max()            # never contradicted by sampling
    assert check(net, q.with_bounds(lo, hi), opts).verdict == Verdict.HOLDS
    assert out.history[0]["lower"] == "sat" or out.history[0]["upper"] == "sat"


def test_bad_queries_are_input_errors():
    with pytest.raises(InputError, match="residual bounds"):
        ConformanceQuery(np.array([[0.0, 1.0]]), np.zeros(1), 0.0, (1.0, -1.0))
    with pytest.raises(InputError, match="slope has shape"):
        ConformanceQuery(np.array([[0.0, 1.0]]), np.zeros(2), 0.0, (-1.0, 1.0))


@pytest.mark.shared
def test_paper_cell_sampled_u_is_broken_over_gamma():
    """Cell 10_10: the paper's sampled U fails on gamma (upper side; found by the falsifier)."""
    cells = SHARED / "taxinet" / "paper_cells.json"
    if not cells.exists():
        pytest.skip("paper_cells.json not present")
    c = json.loads(cells.read_text())["10_10"]
    net = load_network(str(SHARED / "taxinet" / "AllInOne.onnx"))
    scale = np.array([1.0, 1.0, 6.36615, 17.247995])
    box = np.array([[-0.8, 0.8], [-0.8, 0.8], np.array(c["gamma_p_m"]) / scale[2],
                    np.array(c["gamma_theta_deg"]) / scale[3]])
    slope = slope_in_network_units([0.0, 0.0] + c["slope_deg_per_m_and_deg_per_deg"], scale)
    q = ConformanceQuery(box, slope, c["intercept_deg"], tuple(c["U_deg"]))
    res = verify(net, side_spec(q, 1, "upper"), VerifyOptions(timeout_s=60))
    assert res.verdict == Verdict.VIOLATED and res.stats["found_by"] == "falsifier"
    assert q.residual(*res.counterexample)[0] > c["U_deg"][1]


def test_rebloat_never_reverifies_a_held_side_and_widens_undecided_only_when_asked(
        tmp_path, monkeypatch):
    """Sides are independent: a proved side is not re-run; a timed-out side ends the loop
    unless widen_undecided, and then the U it ends with is still proved by a real verify."""
    import checker.conformance as conf

    net, _ = random_case(tmp_path, 23, widths=(8, 8))
    q, x, r = _query(net, np.random.default_rng(2), 1.5)   # wide U: both sides hold
    calls: list[tuple[float, float]] = []
    real_verify = conf.verify

    def flaky(network, spec, options):
        d = spec.queries[0].disjuncts[0]
        calls.append((float(d.a_y[0, 0]), float(d.b[0])))
        if len(calls) == 1:                       # the first side asked: pretend a timeout
            out = real_verify(network, spec, options)
            return type(out)(Verdict.TIMEOUT, None, out.seconds, out.stats)
        return real_verify(network, spec, options)

    monkeypatch.setattr(conf, "verify", flaky)
    opts = VerifyOptions(timeout_s=30)
    out = conf.rebloat(net, q, opts)
    assert not out.verified and out.history[0]["lower"] == "timeout"
    calls.clear()
    out = conf.rebloat(net, q, opts, widen_undecided=True)
    assert out.verified
    lo, hi = out.residual_bounds
    assert lo < q.residual_bounds[0] and hi == q.residual_bounds[1]   # only the timed-out side
    assert len(calls) == 3                         # lower, upper, then lower again only
    assert lo < r.min() and hi > r.max()
    monkeypatch.setattr(conf, "verify", real_verify)
    assert check(net, q.with_bounds(lo, hi), opts).verdict == Verdict.HOLDS
