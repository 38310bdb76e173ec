"""The portable form: the chain computes what it claims, and its query is never easier.

Exact-rational checks (``fractions.Fraction``) on a small ReLU controller: the chain network read
back from its ONNX file equals NN(x) - w.(x - lb) exactly for x >= lb, and at every sampled point
and every corner of the box the exported thresholds leave at least the true violation's slack
(Y_0 - c0 >= NN - W.x - (U_hi + b) and Y_1 - c1 >= (U_lo + b) - (NN - W.x)), W = a * scale
exactly. A planted bug (the float32 slope margin dropped) must break that inequality.
"""
from __future__ import annotations

import itertools
from fractions import Fraction

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from tests.vnngen.conftest import make_mlp
from vnngen import _portable
from vnngen.network import run_onnx

SCALE = (6.36615, 17.247995)
LATENT = [(-0.8, 0.8), (-0.8, 0.8)]


def _exact_affine(w, b, h):
    return [sum((Fraction(float(wij)) * hj for wij, hj in zip(row, h)), Fraction(0))
            + Fraction(float(bi)) for row, bi in zip(w, b)]


def _exact_layers(layers, x):
    """NN(x) in exact rationals over the layers' float32 weights."""
    h = [Fraction(v) for v in x]
    for la in layers:
        h = [max(v, Fraction(0)) for v in h] if la[0] == "relu" else _exact_affine(la[1], la[2], h)
    return h[0]


def _exact_chain(model, x):
    """The exported chain (Gemm transB=1 / Relu) evaluated from its file in exact rationals."""
    inits = {t.name: numpy_helper.to_array(t) for t in model.graph.initializer}
    h = [Fraction(v) for v in x]
    for node in model.graph.node:
        if node.op_type == "Relu":
            h = [max(v, Fraction(0)) for v in h]
        else:
            assert node.op_type == "Gemm"
            h = _exact_affine(inits[node.input[1]], inits[node.input[2]], h)
    return h


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    path = make_mlp(tmp_path_factory.mktemp("p") / "t.onnx", sizes=(4, 6, 5, 1), seed=4)
    model = onnx.load(str(path))
    return model, _portable.affine_chain(model)


def _case(seed):
    rng = np.random.default_rng(seed)
    slope = rng.normal(0, 1, 2)
    state = np.array([[-1.3, -1.1], [4.2, 5.0]]) + rng.normal(0, 0.3, (2, 1))
    u = (-abs(rng.normal(0.5, 0.2)), abs(rng.normal(0.5, 0.2)))
    return slope, float(rng.normal(0, 2)), u, state


def _points(box, rng, n=6):
    box = np.asarray(box, dtype=float)
    corners = [np.array(c) for c in itertools.product(*box)]
    inner = [box[:, 0] + rng.random(4) * (box[:, 1] - box[:, 0]) for _ in range(n)]
    return corners + inner


def _slacks(layers, slope, b, u, num, x):
    """(exported slack - true slack) for both sides at x, exactly."""
    w_exact = [Fraction(0), Fraction(0)] + [Fraction(float(a)) * Fraction(s)
                                          for a, s in zip(slope, SCALE)]
    nn = _exact_layers(layers, x)
    resid = nn - sum((wk * Fraction(v) for wk, v in zip(w_exact, x)), Fraction(0))
    y0 = nn - sum((Fraction(wu) * (Fraction(v) - Fraction(lb))
                   for wu, v, lb in zip(num["w32"], x, num["lb32"])), Fraction(0))
    hi = (y0 - Fraction(num["c0"])) - (resid - Fraction(u[1]) - Fraction(b))
    lo = (-y0 - Fraction(num["c1"])) - (Fraction(u[0]) + Fraction(b) - resid)
    return hi, lo


@pytest.mark.parametrize("seed", range(4))
def test_never_easier_exact(tiny, seed):
    _, layers = tiny
    slope, b, u, state = _case(seed)
    num = _portable.portable_numbers(slope, b, u, state, LATENT, SCALE)
    for x in _points(num["box"], np.random.default_rng(seed)):
        hi, lo = _slacks(layers, slope, b, u, num, x)
        assert hi >= 0 and lo >= 0


def test_planted_bug_dropping_the_margin_is_caught(tiny, monkeypatch):
    """Without the float32 slope margin some corner gets a slack below the true one."""
    _, layers = tiny
    slope, b, u, state = _case(1)
    real = _portable.portable_numbers(slope, b, u, state, LATENT, SCALE)
    assert real["margin"] > 0
    bad = dict(real, c0=real["c0"] + real["margin"], c1=real["c1"] + real["margin"])
    worst = min(min(_slacks(layers, slope, b, u, bad, x)) for x in _points(real["box"],
                                                                          np.random.default_rng(0)))
    assert worst < 0


def test_box_contains_the_domain_exactly():
    slope, b, u, state = _case(2)
    num = _portable.portable_numbers(slope, b, u, state, LATENT, SCALE)
    for (lo, hi), (slo, shi), s in zip(num["box"][2:], state, SCALE):
        assert Fraction(lo) <= Fraction(float(slo)) / Fraction(s) <= Fraction(shi) / Fraction(s)
        assert Fraction(shi) / Fraction(s) <= Fraction(hi)
    for lb, (lo, _) in zip(num["lb32"], num["box"]):
        assert lb <= lo and float(np.float32(lb)) == lb


def test_chain_equals_its_formula_exactly(tiny):
    model, layers = tiny
    slope, b, u, state = _case(3)
    num = _portable.portable_numbers(slope, b, u, state, LATENT, SCALE)
    net = _portable.portable_model(layers, num["lb32"], num["w32"])
    for x in _points(num["box"], np.random.default_rng(3), n=3):
        y = _exact_chain(net, x)
        want = _exact_layers(layers, x) - sum(
            (Fraction(wu) * (Fraction(v) - Fraction(lb))
             for wu, v, lb in zip(num["w32"], x, num["lb32"])), Fraction(0))
        assert y == [want, -want]
    # below lb the carry's ReLU clips: the formula holds on the box only (why lb <= box)
    x = list(np.asarray(num["box"])[:, 0])
    x[2] = num["lb32"][2] - 1.0
    want = _exact_layers(layers, x) - sum((Fraction(wu) * (Fraction(v) - Fraction(lb)) for wu, v, lb
                                           in zip(num["w32"], x, num["lb32"])), Fraction(0))
    assert num["w32"][2] != 0 and _exact_chain(net, x)[0] != want


def test_split_chain_is_exact_everywhere(tiny):
    """The percell chain's carry (relu(x), relu(-x)) recovers x exactly, also outside any box."""
    _, layers = tiny
    w = np.array([0.0, 0.0, 3.25, -1.5], dtype=np.float32)
    net = _portable.split_model(layers, w)
    for x in ([5.0, -7.0, 0.3, -2.2], [-0.1, 0.2, -3.0, 4.0]):
        want = _exact_layers(layers, x) - sum((Fraction(float(wk)) * Fraction(v)
                                               for wk, v in zip(w, x)), Fraction(0))
        assert _exact_chain(net, x) == [want, -want]


def test_float32_evaluation_close_on_the_default_net():
    """onnxruntime on the chain (float32) vs the formula on the original network's outputs."""
    from reach.default_net import default_network_path
    model = onnx.load(default_network_path())
    layers = _portable.affine_chain(model)
    num = _portable.portable_numbers([-0.8, -0.44], -0.7, (-0.4, 0.5),
                                     [[-10.5, -9.7], [-11.3, 2.5]], LATENT, SCALE)
    net = _portable.portable_model(layers, num["lb32"], num["w32"])
    box = np.asarray(num["box"])
    rng = np.random.default_rng(0)
    x = (box[:, 0] + rng.random((20, 4)) * (box[:, 1] - box[:, 0])).astype(np.float32)
    x = x.astype(float)
    want = run_onnx(model, x)[:, 0] - (x - np.asarray(num["lb32"])) @ np.asarray(num["w32"])
    got = run_onnx(net, x)
    assert np.max(np.abs(got[:, 0] - want)) < 1e-5 and np.all(got[:, 1] == -got[:, 0])


def test_not_a_chain_is_refused(tmp_path):
    path = make_mlp(tmp_path / "x.onnx", extra_output=True)
    with pytest.raises(ValueError, match="one input and one output"):
        _portable.affine_chain(onnx.load(str(path)))


def test_numbers_printed_exactly():
    for v in (0.1, -1.5e-7, 13.242700287403027, 1e-20, 3.0):
        text = _portable.format_number(v)
        assert float(text) == v and "e" not in text.lower()
