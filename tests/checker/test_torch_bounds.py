"""The torch bound path (for --device cuda) equals the numpy engine; run here with torch on CPU.

CUDA itself is not exercised by these tests: ``DEVICE_MAP`` sends 'cuda' to torch's CPU device.
"""
from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from checker import torch_bounds as tb  # noqa: E402
from checker.bounds import crown_pre, linear_lower  # noqa: E402
from checker.options import VerifyOptions  # noqa: E402
from checker.spec import Verdict  # noqa: E402
from checker.verify import verify  # noqa: E402
from tests.checker.nets import grid_min_margin, random_case  # noqa: E402


def _close(a, b):
    scale = 1.0 + np.abs(b)
    assert np.all(np.abs(a - b) <= 1e-9 * scale), np.max(np.abs(a - b) / scale)


def _boxes(box, rng, k):
    w = (box[:, 1] - box[:, 0]) * rng.uniform(0.05, 1.0, (k, 1)) ** 2
    lo = box[:, 0] + rng.random((k, len(box))) * (box[:, 1] - box[:, 0] - w)
    return lo, lo + w


@pytest.mark.parametrize("seed", range(6))
def test_torch_bounds_equal_numpy(tmp_path, seed):
    net, spec = random_case(tmp_path, 800 + seed, n_in=3, widths=(16, 12, 10), skip=False)
    rng = np.random.default_rng(seed)
    lo, hi = _boxes(np.asarray(spec.queries[0].input_box), rng, 12)
    a = crown_pre(net, lo, hi)
    b = tb.crown_pre_torch(net, lo, hi, device="cpu")
    for k in a.pre:
        _close(b.pre[k][0], a.pre[k][0])
        _close(b.pre[k][1], a.pre[k][1])
    for k in a.lin:
        for va, vb in zip(a.lin[k], b.lin[k]):
            _close(vb, va)
    ax, ay = rng.normal(size=(3, 3)), rng.normal(size=(3, net.n_outputs))
    c = rng.normal(size=3)
    la, a0a = linear_lower(net, a, ax, ay, c)
    lb, a0b = tb.linear_lower_torch(net, a, ax, ay, c, device="cpu")
    _close(lb, la)
    _close(a0b, a0a)
    # children with the parent's bounds and lines, full and cheap (tighten=False)
    mid = 0.5 * (lo + hi)
    clo = lo.copy()
    clo[:, 0] = mid[:, 0]
    for tighten in (True, False):
        ca = crown_pre(net, clo, hi, a.pre, tighten=tighten, known_lin=a.lin)
        cb = tb.crown_pre_torch(net, clo, hi, a.pre, tighten=tighten, known_lin=a.lin,
                                device="cpu")
        for k in ca.pre:
            _close(cb.pre[k][0], ca.pre[k][0])
            _close(cb.pre[k][1], ca.pre[k][1])


@pytest.mark.parametrize("seed", range(8))
def test_verify_through_torch_path_agrees(tmp_path, monkeypatch, seed):
    """Whole verify() with device 'cuda' mapped to torch on the CPU: same verdict as numpy,
    and no 'unsat' that a dense grid contradicts."""
    net, spec = random_case(tmp_path, 950 + seed, n_in=2, widths=(12, 12), skip=False)
    opts = VerifyOptions(timeout_s=20.0)
    ref = verify(net, spec, opts)
    monkeypatch.setitem(tb.DEVICE_MAP, "cuda", "cpu")
    res = verify(net, spec, VerifyOptions(timeout_s=20.0, device="cuda"))
    assert res.verdict == ref.verdict
    if res.verdict == Verdict.HOLDS:
        assert grid_min_margin(net, spec.queries[0], 201) > 0.0


@pytest.mark.shared
def test_torch_bounds_equal_numpy_on_taxinet():
    from checker.io.onnx_graph import load_network
    from tests.conftest import PAPER_ONNX

    if not PAPER_ONNX.exists():
        pytest.skip("taxinet network not present")
    net = load_network(str(PAPER_ONNX))
    rng = np.random.default_rng(5)
    box = np.array([[-0.8, 0.8], [-0.8, 0.8], [1.1, 1.6], [0.2, 1.0]])
    lo, hi = _boxes(box, rng, 6)
    a = crown_pre(net, lo, hi)
    b = tb.crown_pre_torch(net, lo, hi, device="cpu")
    for k in a.pre:
        _close(b.pre[k][0], a.pre[k][0])
        _close(b.pre[k][1], a.pre[k][1])
    ay = np.zeros((1, net.n_outputs))
    ay[0, 0] = 1.0
    la, _ = linear_lower(net, a, np.zeros((1, 4)), ay, np.zeros(1))
    lb, _ = tb.linear_lower_torch(net, a, np.zeros((1, 4)), ay, np.zeros(1), device="cpu")
    _close(lb, la)
