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
    for every in (0, 1):
        res = verify(net, Spec(2, 1, (hold,)), VerifyOptions(timeout_s=30, attack_every=every))
        assert res.verdict is Verdict.HOLDS


def _valley_net(path):
    """y = 0.25 - relu(x - 0.3) + 2 relu(x - 0.6) on [0, 1]: y <= -0.01 only on (0.56, 0.63),
    not at the centre (0.05) nor at the ends (0.25, 0.35); the slope at the centre is -1."""
    from tests.helpers import save_gemm_chain
    layers = [(np.array([[1.0], [1.0]]), np.array([-0.3, -0.6])),
              (np.array([[-1.0, 2.0]]), np.array([0.25]))]
    return load_network(str(save_gemm_chain(path, layers, batch=1)))


def test_descent_inside_an_open_box_finds_a_violation_its_points_miss(tmp_path):
    from checker.falsify import local_descent, margins
    net = _valley_net(tmp_path / "v.onnx")
    q = Query(np.array([[0.0, 1.0]]), (Disjunct(np.zeros((1, 1)), np.ones((1, 1)),
                                                np.array([-0.01])),))
    x0 = np.array([[0.5], [0.0], [1.0]])
    lo, hi = np.zeros((3, 1)), np.ones((3, 1))
    assert np.all(margins(net, q, x0) > 0)                       # centre and ends hold
    best, m = local_descent(net, q, x0, lo, hi, 8)
    assert m[0] <= 0 and 0.56 < best[0, 0] < 0.63
    assert np.allclose(margins(net, q, best), m)                 # the margins are the points'
    # every run stays in its own box, however far the gradient points
    small_lo, small_hi = np.array([[0.40]]), np.array([[0.45]])
    best, m = local_descent(net, q, np.array([[0.445]]), small_lo, small_hi, 8)
    assert 0.40 <= best[0, 0] <= 0.45 and m[0] > 0
    # the verifier finds it inside branch and bound's first box (falsifier and attack off)
    spec = Spec(1, 1, (q,))
    quiet = dict(timeout_s=30, falsify_samples=0, pgd_steps=0, attack_every=0)
    res = verify(net, spec, VerifyOptions(**quiet))
    assert res.verdict is Verdict.VIOLATED and res.stats["boxes"] == 1
    y = run_onnx(net, res.counterexample[0][None])[0]
    assert y[0] <= -0.01
    off = verify(net, spec, VerifyOptions(**quiet, box_pgd_steps=0))
    assert off.verdict is Verdict.VIOLATED and off.stats["boxes"] > 1


def test_attack_schedule_reads_work_not_the_clock(tmp_path, monkeypatch):
    """The same rounds at the same points of the search, whatever the CPU clock says (a
    loaded machine, spinning BLAS threads): the verdict does not depend on load."""
    import time as real_time

    import checker.verify as verify_mod
    from tests.checker.nets import save_relu_net
    rng = np.random.default_rng(3)
    net = load_network(str(save_relu_net(tmp_path / "n.onnx", rng, 3, [12, 12], 1)))
    box = np.array([[-1.0, 1.0]] * 3)
    xs = box[:, 0] + np.random.default_rng(0).random((20000, 3)) * 2.0
    floor = float(net.evaluate(xs)[:, 0].min())
    # y <= floor - 0.02: holds (sampled minimum less a margin), needs many boxes to prove
    q = Query(box, (Disjunct(np.zeros((1, 3)), np.ones((1, 1)), np.array([floor - 0.02])),))
    opts = VerifyOptions(timeout_s=60, attack_points=16, attack_steps=2, attack_every=20,
                         attack_rounds=5)

    def run():
        res = verify(net, Spec(3, 1, (q,)), opts)
        return res.verdict, res.stats["boxes"], res.stats.get("attack_at_boxes")

    quiet = run()
    assert quiet[2] and len(quiet[2]) == 5                      # the rounds ran, 5 at most
    assert all(b >= 20 * (r + 1) for r, b in enumerate(quiet[2]))  # each after its work

    class Jumpy:                     # a CPU clock that leaps: what load does to a time share
        def __init__(self):
            self.t = 0.0

        def process_time(self):
            self.t += 7.0
            return self.t

        def __getattr__(self, name):
            return getattr(real_time, name)

    monkeypatch.setattr(verify_mod, "time", Jumpy())
    assert run() == quiet
