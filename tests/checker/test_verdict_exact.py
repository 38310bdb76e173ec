"""Verdicts at the exact optimum ± 1e-6: decided, and never on the wrong side.

For random one-hidden-layer ReLU networks the exact minimum m* of a property's margin over the
box is known (activation patterns enumerated, one LP each: tests/checker/exact.py). Each
network gives two properties: its thresholds moved so that the minimum margin is -1e-6 (a
violation 1e-6 deep: ``sat``) and +1e-6 (holds by 1e-6: ``unsat``), as many of one as of the
other. The output layer is scaled so that the float32 margin (error bound x 4) stays below 1e-6 / 4: the
float32 margin the verifier must respect leaves both sides decidable. Required: no ``unsat``
on the sat side, no ``sat`` on the unsat side, every counterexample replayed by onnxruntime, and
nearly all cases decided (by branch and bound; the whole-box MILP, whose proofs need 1e-4 of
solver slack, decides the sat side).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from checker.bab import row_margins
from checker.bounds import crown_pre
from checker.falsify import stack_rows
from checker.io.onnx_graph import load_network
from checker.milp import solve_disjunct
from checker.options import VerifyOptions
from checker.spec import Disjunct, Query, Spec, Verdict
from checker.verify import verify
from tests.checker.exact import exact_disjunct_min
from tests.helpers import ort_eval, save_gemm_chain

DEPTH = 1e-6
N_NETS = 12
OPTS = VerifyOptions(timeout_s=60.0, falsify_samples=64, pgd_steps=10, pgd_restarts=4)


def _case(tmp: Path, seed: int):
    """Network, box and a random 1-2 row disjunct (a_x, a_y, b0) with b0 = 0."""
    rng = np.random.default_rng(seed)
    n_in, hidden = 2 + seed % 2, 5
    layers = [(rng.normal(size=(hidden, n_in)) / np.sqrt(n_in), rng.normal(size=hidden) * 0.3),
              (rng.normal(size=(2, hidden)) * 0.005, rng.normal(size=2) * 0.001)]
    path = save_gemm_chain(tmp / f"n{seed}.onnx", layers)
    lo = rng.uniform(-1.0, 0.0, n_in)
    box = np.stack([lo, lo + rng.uniform(0.3, 1.5, n_in)], axis=1)
    m = int(rng.integers(1, 3))
    a_y = rng.normal(size=(m, 2))
    a_x = rng.normal(size=(m, n_in)) * 0.02 * float(seed % 3 == 0)
    return path, load_network(str(path)), box, a_x, a_y


def _spec(box, a_x, a_y, b) -> Spec:
    return Spec(box.shape[0], a_y.shape[1], (Query(box, (Disjunct(a_x, a_y, b),)),))


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    """(name, net, path, spec, side) for N_NETS networks x {sat, unsat}."""
    tmp = tmp_path_factory.mktemp("exact")
    out = []
    for seed in range(N_NETS):
        path, net, box, a_x, a_y = _case(tmp, seed)
        zero = _spec(box, a_x, a_y, np.zeros(len(a_y)))
        m_star = exact_disjunct_min(net, zero.queries[0], 0)        # min of max_r row_r(x)
        # root float32 margin of these rows: the depth must clear it for both sides to be
        # decidable (else the case is not what this test is about)
        q = zero.queries[0]
        ax, ay, _, _ = stack_rows(q)
        bnd = crown_pre(net, box[None, :, 0], box[None, :, 1])
        assert row_margins(net, bnd, ax, ay, 4.0).max() < 0.25 * DEPTH, seed
        for side, shift in (("sat", m_star + DEPTH), ("unsat", m_star - DEPTH)):
            # margin(x) = max_r(row_r(x) - shift): its minimum is m* - shift = ∓1e-6
            out.append((f"{seed}-{side}", net, path,
                        _spec(box, a_x, a_y, np.full(len(a_y), shift)), side))
    return out


def _replays(path, spec: Spec, cex) -> None:
    """The counterexample lies in the box and onnxruntime's output violates the property."""
    x, y = cex
    q = spec.queries[0]
    assert np.all(x >= q.input_box[:, 0]) and np.all(x <= q.input_box[:, 1])
    y_ort = ort_eval(path, x[None])
    assert np.array_equal(y_ort[0], np.asarray(y, np.float64))
    assert q.violated_at(x[None], y_ort)[0]


def _milp(net, spec: Spec):
    q = spec.queries[0]
    box = q.input_box
    status, cex = solve_disjunct(net, q, box[:, 0], box[:, 1], 0, OPTS, 30.0, isolate=False)
    return {"violated": Verdict.VIOLATED, "holds": Verdict.HOLDS}.get(status, Verdict.UNKNOWN), cex


@pytest.mark.solver
@pytest.mark.parametrize("engine", ["bab", "milp"])
def test_verdicts_one_millionth_from_the_exact_optimum(cases, engine):
    decided = {"sat": 0, "unsat": 0}
    for name, net, path, spec, side in cases:
        if engine == "bab":
            res = verify(net, spec, OPTS)
            verdict, cex = res.verdict, res.counterexample
        else:
            verdict, cex = _milp(net, spec)
        wrong = Verdict.HOLDS if side == "sat" else Verdict.VIOLATED
        assert verdict != wrong, (name, engine, verdict)
        if verdict == Verdict.VIOLATED:
            _replays(path, spec, cex)
        decided[side] += verdict in (Verdict.HOLDS, Verdict.VIOLATED)
    assert sum(s == "sat" for *_, s in cases) == sum(s == "unsat" for *_, s in cases) == N_NETS
    # decided: all but at most two per side (a 1e-6-deep violation is a needle for the search);
    # the MILP proves 'holds' only with 1e-4 of slack for the solver's own tolerance
    # (checker.milp._SOLVER_TOL), so at 1e-6 its unsat side can only be left open
    assert decided["sat"] >= N_NETS - 2, decided
    if engine == "bab":
        assert decided["unsat"] >= N_NETS - 2, decided
