"""The VNN-LIB writer: outward rounding proved with exact rationals, text == Spec, semantics."""
from __future__ import annotations

from fractions import Fraction as F

import numpy as np
import pytest

from checker.io.vnnlib import parse_vnnlib
from reach.systems import taxinet
from tests.vnngen.conftest import synthetic_models
from vnngen.models import Domain, parse_model_entry
from vnngen.network import Form
from vnngen.properties import build_query, format_number

SYS = taxinet()
C = SYS.contract


def _models(n=40, seed=0):
    cells = np.random.default_rng(seed).choice(SYS.grid.n_cells, n, replace=False)
    return [parse_model_entry(e, SYS.grid, "t", "t") for e in synthetic_models(cells, seed)]


@pytest.mark.parametrize("form", list(Form))
@pytest.mark.parametrize("domain", list(Domain))
def test_never_easier_exact(form, domain):
    """Exact rationals: box ⊇ true image of D; violation constants on the larger side by ≥ δ."""
    for m in _models(25):
        q = build_query(m, C, form, domain)
        sbox = m.state_box(domain)
        for k, scale in enumerate(C.state_scale):
            row = q.input_box[C.n_latent + k]
            assert F(row[0]) <= F(sbox[k, 0]) / F(scale) and F(row[1]) >= F(sbox[k, 1]) / F(scale)
        for k in range(C.n_latent):
            assert q.input_box[k].tolist() == [C.latent_low[k], C.latent_high[k]]
        # exact slope in network units vs the weights the query uses
        w_true = [F(0)] * C.n_latent + [F(a) * F(s) for a, s in zip(m.slope, C.state_scale)]
        delta = sum(abs(F(wu) - wt) * max(abs(F(lo)), abs(F(hi)))
                    for wu, wt, (lo, hi) in zip(q.weights, w_true, q.input_box))
        lb, ub = (F(v) for v in m.residual_bounds)
        b = F(m.intercept)
        if form is Form.PORTABLE:          # thresholds on Y_0 = NN − w·(x − lb0)
            lb0 = [F(v) for v in q.carry_offset]
            assert all(a <= F(lo) for a, (lo, _) in zip(lb0, q.input_box))
            k = sum(wt * a for wt, a in zip(w_true, lb0))
            margin = sum(abs(F(wu) - wt) * (F(hi) - a)
                         for wu, wt, a, (_, hi) in zip(q.weights, w_true, lb0, q.input_box))
            assert F(q.c_upper) <= ub + b + k - margin and F(q.c_lower) >= lb + b + k + margin
            continue
        assert F(q.c_upper) <= ub + b - delta
        assert F(q.c_lower) >= lb + b + delta
        assert q.c_upper - q.c_lower <= (ub - lb) + 1e-5       # and not loosened wildly


@pytest.mark.parametrize("form", list(Form))
def test_text_parses_to_the_spec(form):
    for m in _models(10, seed=3):
        q = build_query(m, C, form, Domain.GAMMA)
        got, want = parse_vnnlib(q.vnnlib(), name="t.vnnlib"), q.spec()
        assert (got.n_x, got.n_y) == (want.n_x, want.n_y) == (4, q.n_y)
        (gq,), (wq,) = got.queries, want.queries
        np.testing.assert_array_equal(gq.input_box, wq.input_box)   # printed exactly
        assert len(gq.disjuncts) == 2
        gx = np.random.default_rng(0).uniform(-2, 2, (500, 4))
        gy = np.random.default_rng(1).uniform(-60, 60, (500, q.n_y))
        gy[:, 1:] = gx if form is Form.SKIP else gy[:, 1:]
        np.testing.assert_array_equal(gq.violated_at(gx, gy), wq.violated_at(gx, gy))


def test_spec_semantics_match_the_model():
    """sat iff NN(x) − (a·s + b) leaves U, evaluated on random (x, NN) pairs in all forms."""
    rng = np.random.default_rng(5)
    for m in _models(10, seed=4):
        qs = {f: build_query(m, C, f, Domain.CELL) for f in Form}
        box = qs[Form.IO].input_box
        x = box[:, 0] + rng.random((400, 4)) * (box[:, 1] - box[:, 0])
        s = x[:, 2:] * np.asarray(C.state_scale)
        model_phi = s @ m.slope + m.intercept
        nn = model_phi + rng.uniform(-3, 3, 400)
        resid = nn - model_phi
        lo, hi = m.residual_bounds
        clear = (np.abs(resid - lo) > 1e-6) & (np.abs(resid - hi) > 1e-6)
        truth = (resid > hi) | (resid < lo)
        w = qs[Form.PERCELL].weights
        ys = {Form.IO: nn[:, None], Form.SKIP: np.concatenate([nn[:, None], x], axis=1),
              Form.PERCELL: np.stack([nn - x @ w, x @ w - nn], axis=1)}
        pq = qs[Form.PORTABLE]              # Y_0 = NN − w·(x − lb), Y_1 = −Y_0
        y0 = nn - (x - pq.carry_offset) @ pq.weights
        ys[Form.PORTABLE] = np.stack([y0, -y0], axis=1)
        for f, q in qs.items():
            got = q.spec().queries[0].violated_at(x, ys[f])
            np.testing.assert_array_equal(got[clear], truth[clear])
            assert truth[clear].any() and (~truth[clear]).any()


def test_format_number_round_trips():
    for v in [0.1, -0.8, 1e-20, 123456789.123, 2.0 ** -1074, 40.2043523502637, 1e300, -0.0]:
        assert float(format_number(v)) == v
        assert "e" not in format_number(v)
