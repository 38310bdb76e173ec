"""Cell-projected PGD: the grid tiles the box, candidates stay in the box and reach a violation
in a narrow basin at the box's edge; the verifier's verdicts do not depend on the attack."""
from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from checker.attack import _cells, cell_attack, grid_side
from checker.confirm import run_onnx
from checker.io.onnx_graph import load_network
from checker.options import VerifyOptions
from checker.spec import Disjunct, Query, Spec, Verdict
from checker.verify import verify


def test_grid_cells_tile_the_box():
    lo, hi = np.array([0.0, -1.0, 2.0]), np.array([1.0, 1.0, 2.5])
    for k in (2, 3, 4):
        clo, chi = _cells(lo, hi, k, k ** 3, np.random.default_rng(0))
        assert len({tuple(np.round(c, 12)) for c in clo}) == k ** 3      # every cell once
        assert np.allclose(np.prod(chi - clo, axis=1).sum(), np.prod(hi - lo))
        assert np.all(clo >= lo) and np.all(chi <= hi + 1e-12)
    assert grid_side(3, 100, 0) == 2 and grid_side(3, 100, 5) == 4 and grid_side(30, 100, 3) == 1


def _two_basin_net(path):
    """y = relu(x0 - 0.9) * 10 - relu(0.2 - x0) * 0.5 + 0.02 - 0.01 x1 on [0, 1]^2.

    y falls slowly towards x0 = 0 (a wide basin where y stays above -0.1) and steeply below
    -0.2 only for x0 > ~0.92 (a narrow basin at the right edge)."""
    w1 = np.array([[1.0, 0.0], [-1.0, 0.0]], np.float32)
    b1 = np.array([-0.9, 0.2], np.float32)
    w2 = np.array([[-10.0, -0.5]], np.float32)
    nodes = [helper.make_node("Gemm", ["x", "W1", "b1"], ["h"], transB=1),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("Gemm", ["r", "W2", "b2"], ["z"], transB=1),
             helper.make_node("Gemm", ["x", "Wx", "b3"], ["s"], transB=1),
             helper.make_node("Add", ["z", "s"], ["y"])]
    inits = [numpy_helper.from_array(a, n) for a, n in (
        (w1, "W1"), (b1, "b1"), (w2, "W2"), (np.zeros(1, np.float32), "b2"),
        (np.array([[0.0, -0.01]], np.float32), "Wx"), (np.array([0.02], np.float32), "b3"))]
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT,
                                                                      [1, 2])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 1])], inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), path)
    return load_network(str(path))


def test_cell_attack_stays_in_cells_and_finds_the_narrow_basin(tmp_path):
    net = _two_basin_net(tmp_path / "n.onnx")
    box = np.array([[0.0, 1.0], [0.0, 1.0]])
    # violation y <= -0.2: only for x0 > ~0.92 (about 8 % of the box)
    q = Query(box, (Disjunct(np.zeros((1, 2)), np.ones((1, 1)), np.array([-0.2])),))
    cands = cell_attack(net, q, np.random.default_rng(0), 1, points=64, steps=20)
    assert np.all(cands >= box[:, 0]) and np.all(cands <= box[:, 1])
    y = run_onnx(net, cands[:1])[0]
    assert y[0] <= -0.2


def test_verify_with_the_attack_off_or_on_gives_the_same_verdicts(tmp_path):
    net = _two_basin_net(tmp_path / "n.onnx")
    box = np.array([[0.0, 0.8], [0.0, 1.0]])
    hold = Query(box, (Disjunct(np.zeros((1, 2)), np.ones((1, 1)), np.array([-0.1])),))
    for share in (0.0, 1.0):
        res = verify(net, Spec(2, 1, (hold,)), VerifyOptions(timeout_s=30, attack_share=share))
        assert res.verdict is Verdict.HOLDS
