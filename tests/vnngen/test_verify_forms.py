"""The same cell exported in all three forms gets the same verdict from ``checker.verify``."""
from __future__ import annotations

import json

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from checker.spec import Verdict

# interface #4 (checker engine, built concurrently): skip only while it is not in the tree
verify = pytest.importorskip("checker.verify").verify
VerifyOptions = pytest.importorskip("checker.options").VerifyOptions
from tests.conftest import PAPER_ONNX, SHARED
from tests.vnngen.conftest import synthetic_models
from vnngen.network import Form, read_onnx, run_onnx
from vnngen.query import query_for_cell


def _verdicts(tmp_path, cell, models, net, domain="gamma", timeout=60.0):
    """Verdict per form; each VIOLATED counterexample is re-checked against the model here."""
    out = {}
    for form in Form:
        b = query_for_cell(cell, models=str(models), network=str(net), form=form, domain=domain)
        onnx_path, _ = b.write(str(tmp_path / form.value))
        res = verify(load_network(onnx_path), b.spec, VerifyOptions(timeout_s=timeout))
        out[form] = res.verdict
        if res.verdict is Verdict.VIOLATED:
            x = np.asarray(res.counterexample[0], dtype=float).reshape(1, -1)
            nn = run_onnx(read_onnx(str(net)), x)[0, 0]
            m = b.query.model
            resid = nn - (x[0, 2:] * np.array([6.36615, 17.247995])) @ m.slope - m.intercept
            lo, hi = m.residual_bounds
            assert resid >= hi - 1e-3 or resid <= lo + 1e-3, (form, resid, lo, hi)
    return out


def _tiny_models(tmp_path, net, u_scale):
    """A model of the tiny net on one cell: least squares over samples, U = u_scale x range."""
    [entry] = synthetic_models([5000])
    gamma = np.array(entry["gamma"])
    rng = np.random.default_rng(0)
    s = gamma[:, 0] + rng.random((300, 2)) * (gamma[:, 1] - gamma[:, 0])
    x = np.concatenate([rng.uniform(-0.8, 0.8, (300, 2)), s / [6.36615, 17.247995]], axis=1)
    y = run_onnx(read_onnx(str(net)), x)[:, 0]
    a, *_ = np.linalg.lstsq(np.c_[s, np.ones(300)], y, rcond=None)
    r = y - np.c_[s, np.ones(300)] @ a
    mid, half = (r.max() + r.min()) / 2, (r.max() - r.min()) / 2
    entry.update(slope=a[:2].tolist(), intercept=float(a[2] + mid),
                 U=[-u_scale * half, u_scale * half])
    p = tmp_path / f"m{u_scale}.json"
    p.write_text(json.dumps([entry]))
    return p


@pytest.mark.parametrize("u_scale, expected", [(0.5, Verdict.VIOLATED), (3.0, Verdict.HOLDS)])
def test_forms_agree_tiny(tmp_path, tiny_net, u_scale, expected):
    models = _tiny_models(tmp_path, tiny_net, u_scale)
    got = _verdicts(tmp_path, "cell_5000", models, tiny_net)
    assert set(got.values()) == {expected}, got


@pytest.mark.shared
@pytest.mark.slow
@pytest.mark.parametrize("cell, expected", [("cell_10_10", Verdict.VIOLATED),
                                            ("cell_30_30", Verdict.HOLDS)])
def test_forms_agree_paper(tmp_path, cell, expected):
    """The 2024 verdicts (prop_10_10 sat, prop_30_30 unsat) in all three forms, domain cell."""
    paper = SHARED / "taxinet" / "paper_cells.json"
    if not (paper.exists() and PAPER_ONNX.exists()):
        pytest.skip("../shared absent")
    got = _verdicts(tmp_path, cell, paper, PAPER_ONNX, domain="cell", timeout=120.0)
    assert set(got.values()) == {expected}, got

