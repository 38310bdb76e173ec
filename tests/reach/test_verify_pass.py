"""The verified-U pass (`reach verify`): sound U, wider where the sample was broken, resumable.

A small ReLU controller in TaxiNet's contract (exactly linear state part plus random ReLU units
on all inputs, so U is non-trivial and the verifier decides in seconds) on a few cells of the
128 x 128 grid. The containment tests try to break the verified U with dense samples, corners and
the checker's PGD; the reach test simulates the abstract loop with the verified U and the true
network loop and checks both stay in the new reach sets.
"""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import onnx
import pytest
from onnx import TensorProto, helper, numpy_helper

from checker.falsify import falsify
from checker.conformance import side_spec
from checker.options import VerifyOptions
from reach.engine.reach_step.reachability import ReachOptions
from reach.base.verdicts import VerifiedStatus
from reach.engine.proofs.verified_step import VerifyPassOptions, cell_query, verify_cell
from reach.cli.main import main
from reach.base.options import PipelineOptions
from reach.passes.scaffold import RunRequest
from reach.systems.registry import build_system
from reach.systems.inputs import load_controller
from reach.passes.analysis import run
from reach.store.run_store import RunStore
from reach.graph.stored_graphs import verified_graph
from reach.results.summary import verified_summary
from reach.passes.verify import verify_run
from tests.helpers import rk4_feedback_step

CELLS = [8256, 8257]     # near p = 0, theta = 0 on 128 x 128
VO = VerifyOptions(timeout_s=60.0)


def _controller(path: Path, seed: int = 3) -> Path:
    """phi = -4.7 p^ - 7.6 th^ + 0.5 z1 + sum_j v_j relu(r_j . x + c_j) (v small)."""
    rng = np.random.default_rng(seed)
    r = rng.normal(size=(4, 6))
    w1 = np.concatenate([np.eye(4), -np.eye(4), r], axis=1)
    gain = np.array([0.5, 0.0, -4.7, -7.6])
    w2 = np.concatenate([gain, -gain, 0.4 * rng.normal(size=6)])[:, None]
    b1 = np.concatenate([np.zeros(8), 0.3 * rng.normal(size=6)])
    inits = [numpy_helper.from_array(w1.astype(np.float32), "w1"),
             numpy_helper.from_array(b1.astype(np.float32), "b1"),
             numpy_helper.from_array(w2.astype(np.float32), "w2")]
    nodes = [helper.make_node("MatMul", ["input", "w1"], ["h0"]),
             helper.make_node("Add", ["h0", "b1"], ["h"]),
             helper.make_node("Relu", ["h"], ["r"]),
             helper.make_node("MatMul", ["r", "w2"], ["output"])]
    g = helper.make_graph(nodes, "tinyv", [helper.make_tensor_value_info(
        "input", TensorProto.FLOAT, [1, 4])], [helper.make_tensor_value_info(
            "output", TensorProto.FLOAT, [1, 1])], inits)
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), str(path))
    return path


@pytest.fixture(scope="module")
def small_run_base(tmp_path_factory: pytest.TempPathFactory) -> str:
    """A run of the tiny controller on CELLS (cheap linearization options), built once per
    module and never written: tests get their own copy (``small_run``)."""
    d = tmp_path_factory.mktemp("vrun")
    net = _controller(d / "tiny.onnx")
    req = RunRequest(network_path=str(net), run_dir=str(d / "run"), cells=CELLS)
    run(req, PipelineOptions(n_sims=40, n_regression=2000), ReachOptions(), progress=False)
    return str(d / "run")


@pytest.fixture
def small_run(small_run_base: str, tmp_path: Path) -> str:
    """This test's own copy of the small run (tests store verified U and stats into it)."""
    shutil.copytree(small_run_base, tmp_path / "small_run")
    return str(tmp_path / "small_run")


def _setup(run_dir: str):
    with RunStore.open(run_dir) as st:
        meta = st.meta()
        models = {k: st.cell(k) for k in CELLS}
    system = build_system(meta["system"], tuple(meta["grid"]))
    return system, load_controller(meta["network"], system), models


def _residual_extremes(system, net, model: dict, rng: np.random.Generator) -> tuple[float, float]:
    """Min/max of N - (a.s + b) at dense samples, corners and PGD points of gamma x latents."""
    q, _ = cell_query(system, model)
    box = q.input_box
    pts = [box[:, 0] + rng.random((20000, 4)) * (box[:, 1] - box[:, 0])]
    corners = (np.arange(16)[:, None] >> np.arange(4)[None]) & 1
    pts.append(np.where(corners == 1, box[:, 1], box[:, 0]))
    for side in ("lower", "upper"):
        spec = side_spec(q, 1, side)
        pts.append(falsify(net, spec.queries[0], rng, 256, 60, 16))
    x = np.concatenate(pts)
    c = system.contract
    s = x[:, c.n_latent:] * np.asarray(c.state_scale)
    res = net.evaluate(x)[:, 0] - (s @ np.asarray(model["slope"]) + model["intercept"])
    return float(res.min()), float(res.max())


def test_verified_u_contains_network_residual(small_run: str) -> None:
    system, net, models = _setup(small_run)
    rng = np.random.default_rng(0)
    for k, m in models.items():
        r = verify_cell(system, net, k, m, VO, ReachOptions())
        assert r.status in (VerifiedStatus.VERIFIED, VerifiedStatus.VERIFIED_UNRESOLVED), r
        lo, hi = _residual_extremes(system, net, m | {"U": r.verified_U}, rng)
        assert r.verified_U[0] <= lo and hi <= r.verified_U[1], (k, r.verified_U, lo, hi)
        if r.rounds == 1:       # the sampled U held: it is kept, and so are the stored edges
            assert r.verified_U == m["U"] and not r.grew
            assert [f"cell_{s}" for s in r.successors] == m["successors"]


def test_reach_leaving_gamma_with_verified_u_is_unresolved(small_run: str) -> None:
    system, net, models = _setup(small_run)
    k, m = CELLS[0], models[CELLS[0]]
    mid = 0.5 * sum(m["U"])
    tight = m | {"gamma": m["box"], "U": [mid - 0.05, mid + 0.05]}   # γ = the cell itself
    r = verify_cell(system, net, k, tight, VO, ReachOptions())
    assert r.grew and r.status is VerifiedStatus.VERIFIED_UNRESOLVED
    assert r.successors == [] and r.fields("h")["verified_leaves_grid"] is True
    assert verified_graph(system.grid.n_cells, [tight | r.fields("h")]).unsafe >= {k}


def test_broken_sampled_u_grows_and_reach_contains_simulations(small_run: str) -> None:
    system, net, models = _setup(small_run)
    k, m = CELLS[0], models[CELLS[0]]
    mid = 0.5 * sum(m["U"])
    narrow = m | {"U": [mid - 0.05, mid + 0.05]}          # certainly broken
    rng = np.random.default_rng(1)
    lo, hi = _residual_extremes(system, net, narrow, rng)
    assert lo < narrow["U"][0] and hi > narrow["U"][1]
    # growth 1: U ends within the pad of the extreme residuals found, so the containment
    # below would catch an error of a few 1e-3 deg (the default x1.1 leaves ~10 % slack)
    r = verify_cell(system, net, k, narrow, VO, ReachOptions(), VerifyPassOptions(growth=1.0))
    assert r.grew and r.rounds > 1
    assert r.verified_U[0] < narrow["U"][0] and r.verified_U[1] > narrow["U"][1]
    # the checker's counterexamples (onnxruntime-confirmed) are network residuals too
    lo = min([lo] + [h["residual_lower"] for h in r.history if "residual_lower" in h])
    hi = max([hi] + [h["residual_upper"] for h in r.history if "residual_upper" in h])
    assert r.verified_U[0] <= lo and hi <= r.verified_U[1], (r.verified_U, lo, hi)
    assert r.verified_U[0] > lo - 0.01 and r.verified_U[1] < hi + 0.01     # tight: test bites
    assert r.status is VerifiedStatus.VERIFIED and r.reach is not None
    final, ivals = np.asarray(r.reach.final_box), np.asarray(r.reach.interval_boxes)
    # dense simulation: abstract loop with u(t) in the verified U, and the network loop
    box, a, b = np.asarray(m["box"]), np.asarray(m["slope"]), m["intercept"]
    n, steps = 400, 100
    x = box[:, 0] + rng.random((n, 2)) * (box[:, 1] - box[:, 0])
    xn = x.copy()
    u = rng.uniform(*r.verified_U, size=(n,))
    z = rng.uniform(-0.8, 0.8, size=(n, 2))
    dt = system.step_s / steps
    c = system.contract
    for i in range(steps):
        if i % 10 == 0:                                   # piecewise-constant u(t)
            u = np.where(rng.random(n) < 0.5, r.verified_U[0], r.verified_U[1])
        x = _rk4(system.plant.f, x, lambda s: s @ a + b + u, dt)
        xn = _rk4(system.plant.f, xn,
                  lambda s: net.evaluate(c.network_input(s, z))[:, 0], dt)
        for pts in (x, xn):
            inside = np.all((pts >= ivals[i][:, 0] - 1e-9) & (pts <= ivals[i][:, 1] + 1e-9), 1)
            assert inside.all(), (i, pts[~inside][:3], ivals[i])
    for pts in (x, xn):
        assert np.all((pts >= final[:, 0] - 1e-9) & (pts <= final[:, 1] + 1e-9))
        for p in pts:                                     # each end lies in a listed successor
            assert any(np.all((p >= system.grid.box(s)[:, 0]) & (p <= system.grid.box(s)[:, 1]))
                       for s in r.successors) or r.leaves_grid


_rk4 = rk4_feedback_step                 # one RK4 step of x' = f(x, phi(x))


def test_timeout_claims_nothing_and_retries_with_wider_u(small_run: str) -> None:
    system, net, models = _setup(small_run)
    k, m = CELLS[0], models[CELLS[0]]
    # a deadline that passes during falsification: every side that is not violated TIMEOUTs
    r = verify_cell(system, net, k, m, VerifyOptions(timeout_s=1e-6), ReachOptions(),
                    VerifyPassOptions(undecided_retries=2, undecided_widen=1.5))
    assert r.status is VerifiedStatus.UNDECIDED and r.verified_U is None
    assert r.fields("h")["verified_leaves_grid"] and r.successors == []
    us = [h["U"] for h in r.history]
    assert len(us) == 3 and all(b[0] < a[0] and b[1] > a[1] for a, b in zip(us, us[1:]))


def test_pass_stores_fields_resumes_and_summarizes(small_run: str,
                                                   capsys: pytest.CaptureFixture) -> None:
    rep = verify_run(small_run, CELLS, VO, progress=False)
    assert rep.computed == len(CELLS) and rep.skipped == 0
    with RunStore.open(small_run) as st:
        m = st.cell(CELLS[0])
    assert m["verified_status"] in ("verified", "verified_unresolved")
    assert len(m["verified_U"]) == 2 and m["verified_U"][0] <= m["verified_U"][1]
    again = verify_run(small_run, CELLS, VO, progress=False)
    assert again.computed == 0 and again.skipped == len(CELLS)
    # other pass options -> another hash -> recomputed; two workers give the same fields
    par = verify_run(small_run, CELLS, VO, VerifyPassOptions(skip_unsafe=False), workers=2,
                     progress=False)
    assert par.computed == len(CELLS)
    with RunStore.open(small_run) as st:
        m2 = st.cell(CELLS[0])
    assert m2["verified_U"] == m["verified_U"] and m2["verified_hash"] != m["verified_hash"]
    v = verified_summary(small_run)
    assert v is not None and v["cells_with_verified_fields"] == len(CELLS)
    assert main(["summary", small_run]) == 0
    assert "P1 (verified U)" in capsys.readouterr().out
    assert main(["verify", small_run, "--cells", f"cell_{CELLS[1]}", "--json", "--check-unsafe",
                 "--timeout", "60", "--no-progress"]) == 0
    assert '"skipped": 1' in capsys.readouterr().out
    assert main(["show", small_run, f"cell_{CELLS[0]}"]) == 0
    assert "verified: verified" in capsys.readouterr().out


def test_cli_errors_are_one_line(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["verify", str(tmp_path / "nope")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("reach: error:") and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_verified_graph_uses_only_verified_successors() -> None:
    def cell(k, succ, vsucc, status="verified", vleaves=False):
        return {"id": f"cell_{k}", "successors": [f"cell_{s}" for s in succ], "status": "ok",
                "leaves_grid": False, "verified_status": status,
                "verified_successors": [f"cell_{s}" for s in vsucc],
                "verified_leaves_grid": vleaves}
    # sampled: 0 -> 1, 1 -> 1; verified: 0 -> 2 (undecided), 1 -> 1; 3 never verified
    models = [cell(0, [1], [2]), cell(1, [1], [1]), cell(2, [2], [], "undecided", True)]
    g = verified_graph(4, models)
    assert g.successors == {0: [2], 1: [1], 2: []}
    assert g.unsafe == frozenset({2, 3})
    from reach.graph.cell_graph import safe_region
    assert safe_region(g).safe_mask.tolist() == [False, True, False, False]
