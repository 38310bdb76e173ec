"""The batched chain CROWN rows equal the general per-box rows, and enclose sampled values."""
import numpy as np
import pytest

import checker.bounds as bounds
from checker.crown_chain import is_chain
from checker.io.onnx_graph import Affine

from tests.checker.nets import random_case


def _subboxes(box, rng, n):
    """n random sub-boxes of box (n_in, 2), some thin, some wide."""
    w = (box[:, 1] - box[:, 0]) * rng.uniform(0.02, 1.0, (n, 1)) ** 2
    lo = box[:, 0] + rng.random((n, len(box))) * (box[:, 1] - box[:, 0] - w)
    return lo, lo + w


def _pre_values(net, x):
    """Inputs of every ReLU node for points x."""
    vals = [x]
    for node in net.nodes[1:]:
        if isinstance(node, Affine):
            vals.append(node.bias + sum(vals[p] @ w.T for p, w in zip(node.parents,
                                                                        node.weights)))
        else:
            vals.append(np.maximum(vals[node.parent], 0.0))
    return {k: vals[node.parent] for k, node in enumerate(net.nodes) if not
            isinstance(node, Affine) and k > 0}


@pytest.mark.parametrize("seed", range(8))
def test_chain_rows_equal_general_rows_and_enclose_samples(tmp_path, monkeypatch, seed):
    net, spec = random_case(tmp_path, 500 + seed, n_in=3, widths=(12, 10, 8), skip=False)
    assert is_chain(net)
    rng = np.random.default_rng(seed)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 40)
    fast = bounds.crown_pre(net, lo, hi)
    monkeypatch.setattr(bounds, "is_chain", lambda _net: False)
    slow = bounds.crown_pre(net, lo, hi)
    for k in fast.pre:
        for a, b in zip(fast.pre[k], slow.pre[k]):
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)
    for i in range(0, 40, 7):
        x = lo[i] + rng.random((300, 3)) * (hi[i] - lo[i])
        for k, v in _pre_values(net, x).items():
            assert np.all(v >= fast.pre[k][0][i] - 1e-9) and np.all(v <= fast.pre[k][1][i] + 1e-9)


def test_skip_connections_are_not_a_chain(tmp_path):
    net, _ = random_case(tmp_path, 3, widths=(6, 6), skip=True)
    assert not is_chain(net)


@pytest.mark.parametrize("seed", range(6))
def test_inherited_linear_bounds_hold_and_tighten(tmp_path, seed):
    """A parent's lines (Bounds.lin) hold on its box; a half box bounded with them encloses its
    samples, stays inside the parent's bounds and the half's own IBP, and its own lines hold."""
    net, spec = random_case(tmp_path, 700 + seed, n_in=3, widths=(12, 10, 8), skip=False)
    rng = np.random.default_rng(seed)
    lo, hi = _subboxes(np.asarray(spec.queries[0].input_box), rng, 10)
    parent = bounds.crown_pre(net, lo, hi)
    assert parent.lin is not None
    mid = 0.5 * (lo + hi)
    dim = rng.integers(0, 3, len(lo))
    clo, chi = lo.copy(), hi.copy()
    chi[np.arange(len(lo)), dim] = mid[np.arange(len(lo)), dim]
    child = bounds.crown_pre(net, clo, chi, known=parent.pre, known_lin=parent.lin)
    ibp = bounds.interval(net, clo, chi)
    for b in range(len(lo)):
        xp = lo[b] + rng.random((2000, 3)) * (hi[b] - lo[b])
        xc = clo[b] + rng.random((2000, 3)) * (chi[b] - clo[b])
        zp, zc = _pre_values(net, xp), _pre_values(net, xc)
        for k, (al, cl, au, cu) in parent.lin.items():
            assert np.all(xp @ al[b].T + cl[b] <= zp[k] + 1e-9)
            assert np.all(xp @ au[b].T + cu[b] >= zp[k] - 1e-9)
        for k, (l, u) in child.pre.items():
            il, iu = ibp[net.nodes[k].parent]
            assert np.all(zc[k] >= l[b] - 1e-9) and np.all(zc[k] <= u[b] + 1e-9)
            assert np.all(l[b] >= np.maximum(il[b], parent.pre[k][0][b]) - 1e-12)
            assert np.all(u[b] <= np.minimum(iu[b], parent.pre[k][1][b]) + 1e-12)
        for k, (al, cl, au, cu) in child.lin.items():
            assert np.all(xc @ al[b].T + cl[b] <= zc[k] + 1e-9)
            assert np.all(xc @ au[b].T + cu[b] >= zc[k] - 1e-9)
