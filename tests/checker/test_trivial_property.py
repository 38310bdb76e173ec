"""Properties whose violation set is the whole input box (no output constraint)."""
from __future__ import annotations

import numpy as np

from checker.falsify import margin_and_grad, margins
from checker.io.onnx_graph import load_network
from checker.io.vnnlib import parse_vnnlib
from checker.options import VerifyOptions
from checker.verify import verify
from tests.checker.frontend_nets import HEAD, write_net


def test_empty_disjunct_has_margin_minus_inf(tmp_path):
    net = load_network(write_net(tmp_path / "n.onnx"))
    spec = parse_vnnlib(HEAD + "(assert (>= X_0 -1))(assert (<= X_0 1))"
                        "(assert (>= X_1 -1))(assert (<= X_1 1))")
    (q,) = spec.queries
    assert [len(d.b) for d in q.disjuncts] == [0]
    x = np.zeros((3, 2))
    assert np.all(margins(net, q, x) == -np.inf)
    m, g = margin_and_grad(net, q, x)
    assert np.all(m == -np.inf) and np.all(g == 0)


def test_box_without_a_float32_point_is_unknown_not_unsat(tmp_path):
    """X_0 = 0.1 exactly: no float32 input lies in the box, so nothing can be confirmed; the
    violation set is still the whole (non-empty) box, so 'unsat' would be wrong."""
    net = load_network(write_net(tmp_path / "n.onnx"))
    spec = parse_vnnlib(HEAD + "(assert (>= X_0 0.1))(assert (<= X_0 0.1))"
                        "(assert (>= X_1 -1))(assert (<= X_1 1))")
    res = verify(net, spec, VerifyOptions(timeout_s=30))
    assert res.verdict.value == "unknown"


def test_one_trivial_case_beside_a_real_one_is_sat(tmp_path):
    net = load_network(write_net(tmp_path / "n.onnx"))
    spec = parse_vnnlib(HEAD + "(assert (or (and (>= X_0 -1) (<= X_0 0) (>= X_1 -1) (<= X_1 0)"
                        " (>= Y_0 5)) (and (>= X_0 0) (<= X_0 1) (>= X_1 0) (<= X_1 1))))")
    res = verify(net, spec, VerifyOptions(timeout_s=30))
    assert res.verdict.value == "sat" and res.stats["found_by"] == "no output constraint"
    x, _ = res.counterexample
    assert np.all((0 <= x) & (x <= 1))
