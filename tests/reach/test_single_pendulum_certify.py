"""`reach certify` on the single pendulum (no latents): falsification first, the certified
cells, the property in `reach summary --json`, a rerun that redoes nothing; the bad-input
errors of certify; the pendulum's conformance queries through `vnngen export` and `checker`
(verified U: unsat, agreeing with the cell-bounds proof; a planted too-narrow U: sat with an
onnxruntime-confirmed counterexample)."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from reach.cli.main import main
from reach.store.run_store import RunStore
from tests.helpers import assert_one_line_error, ort_eval

SHARED = Path(__file__).resolve().parents[3] / "shared"
ONNX = SHARED / "archcomp" / "single_pendulum.onnx"


def needs_onnx(test):
    """Reads ../shared/archcomp: marked ``shared`` (tests/conftest.py), skipped without it."""
    return pytest.mark.shared(pytest.mark.skipif(not ONNX.exists(),
                                                 reason="../shared/archcomp not present")(test))


GRID = "11x9"


def _ort(path: Path):
    """The ONNX controller run by onnxruntime (independent of reach's own evaluators)."""
    return lambda x: ort_eval(path, x)[:, 0]


def _certify(run: Path) -> tuple[list, str]:
    """`reach certify RUN --system single_pendulum --grid 11x9 --cells reachable` through the
    library call the CLI makes, with fewer simulations per cell (speed only; the options are
    stored, so a rerun with the same ones resumes)."""
    from reach.engine.reach_step.reachability import ReachOptions
    from reach.certify.workflow import CertifyRequest, certify
    from reach.base.options import GammaGrowth, PipelineOptions
    from reach.systems import single_pendulum

    out: list[str] = []
    po = PipelineOptions(gamma_growth=GammaGrowth.ESCAPE, n_sims=24, n_regression=400,
                         **single_pendulum().pipeline_defaults())
    req = CertifyRequest(run_dir=str(run), network_path=str(ONNX), system="single_pendulum",
                         grid_shape=(11, 9), progress=False, cells="reachable")
    stages = certify(req, po, ReachOptions(), echo=out.append)
    return stages, "\n".join(out)


@pytest.fixture(scope="module")
def certified(tmp_path_factory):
    """One certify of the pendulum's reachable cells on a coarse grid, and what it echoed."""
    if not ONNX.exists():
        pytest.skip("../shared/archcomp not present")
    run = tmp_path_factory.mktemp("sp") / "cert"
    stages, out = _certify(run)
    assert stages[0].name == "analysis" and stages[0].computed > 0
    return run, out


@needs_onnx
@pytest.mark.slow
def test_certify_falsifies_first_then_certifies_the_reachable_cells(certified, capsys):
    run, out = certified
    lines = out.splitlines()
    first_stage = next(i for i, s in enumerate(lines) if "1/7" in s)
    assert lines[first_stage].startswith("round 1: ")
    violated = next(i for i, s in enumerate(lines) if "continuous controller): VIOLATED" in s)
    assert violated < first_stage                                   # falsified before proofs
    assert any("no proof is spent on it" in s for s in lines[:first_stage])
    assert "held every 0.05 s controller): no counterexample" in out
    assert "round 2" not in out                     # violated: one round of reachable cells

    assert main(["summary", str(run), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    p = s["property"]
    assert p["answer"] == "violated" and p["controller"] == "continuous"
    assert not p["proof"]["holds"]
    # the counterexample replays with onnxruntime outside θ ∈ [0, 1] in the window
    from reach.graph.falsify import simulate_loop
    from reach.systems import single_pendulum
    xs = simulate_loop(single_pendulum().plant, _ort(ONNX),
                       np.asarray(p["counterexample"]["start"])[None], 1.0, 1e-3)
    assert xs[500:, 0, 0].max() > 1.0
    # cells certified, the others with a reason; only the property's cells were computed
    c = s["certified"]
    assert c["certified_cells"] > 0 and not c["p1"]["complete"]
    assert c["certified_cells"] + sum(c["not_certified"].values()) == 11 * 9
    assert 0 < s["cells_done"] < 11 * 9
    # the bounds run is the 20 Hz run of those cells, its falsification stored with it
    with RunStore.open(str(run / "bounds-20hz")) as st:
        meta = st.meta()
    assert meta["hz"] == 20.0 and meta["property_falsification"]["period_s"] == 0.05
    from reach.cli.main import _bounds_run_property
    held = _bounds_run_property(str(run), "single_pendulum")   # `certify --json`'s entry
    assert held["controller"] == "held every 0.05 s" and held["counterexample"] is None
    assert held["answer"] in ("proven", "unknown") and held["graph_step_s"] == pytest.approx(0.05)
    with RunStore.open(str(run)) as st:
        meta = st.meta()
    assert meta["property_falsification"]["period_s"] is None
    assert meta["certify"]["cells"] == "reachable" and meta["certify"]["bounds_run"] == \
        "bounds-20hz"


@needs_onnx
@pytest.mark.slow
def test_certify_rerun_redoes_nothing(certified, capsys, tmp_path):
    run = Path(shutil.copytree(certified[0], tmp_path / "cert"))     # this test's own copy
    stages, out = _certify(run)
    assert "VIOLATED" in out and "no proof is spent" in out
    assert stages and all(st.computed == 0 for st in stages), stages
    # the CLI resumes with the run's cell set (reachable), refusing nothing but other options
    assert main(["certify", str(run), "--no-progress", "--json"]) == 2
    assert "--recompute" in capsys.readouterr().err


@needs_onnx
@pytest.mark.slow
def test_pendulum_queries_through_vnngen_and_checker(certified, tmp_path, capsys):
    """Certified cells exported with their verified U: the checker proves them (unsat), as the
    cell-bounds pass did; the same cells with U shrunk to a point: sat, and the
    counterexample is outside that U under onnxruntime."""
    from vnngen.cli import main as vnngen_main
    from checker.cli import main as checker_main

    run, _ = certified
    with RunStore.open(str(run)) as st:
        models = list(st.cells(st.meta()["options_hash"]))
    cert = [m for m in models if m.get("verified_status") == "verified"
            and m.get("verified_method") == "cell-bounds"][:2]
    assert len(cert) == 2
    ids = ",".join(m["id"] for m in cert)
    bench = tmp_path / "bench"
    assert vnngen_main(["export", "--run", str(run), "--cells", ids, "--out", str(bench),
                        "--verified-u", "--form", "portable", "--no-progress"]) == 0
    capsys.readouterr()
    for m in cert:
        assert checker_main(["verify", m["id"], "--bench", str(bench), "--json",
                             "--timeout", "60"]) == 0
        assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["result"] == "unsat"

    # planted: U shrunk to its midpoint (a model no network of this kind meets on a box)
    shrunk = []
    for m in cert:
        u = m.get("verified_U") or m["U"]
        mid = 0.5 * (u[0] + u[1])
        shrunk.append({**m, "U": [mid, mid], "verified_U": None})
    path = tmp_path / "shrunk.json"
    path.write_text(json.dumps(shrunk))
    bad = tmp_path / "bad"
    assert vnngen_main(["export", "--models", str(path), "--system", "single_pendulum",
                        "--grid", GRID, "--network", str(ONNX), "--cells", "all",
                        "--out", str(bad), "--form", "io", "--no-progress"]) == 0
    capsys.readouterr()
    ort = _ort(ONNX)
    for m in shrunk:
        assert checker_main(["verify", m["id"], "--bench", str(bad), "--json",
                             "--timeout", "60"]) == 0
        r = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert r["result"] == "sat", r
        x = np.asarray(r["counterexample"]["X"], dtype=float)
        box = np.asarray(m["gamma"], dtype=float)
        assert np.all(x >= box[:, 0] - 1e-9) and np.all(x <= box[:, 1] + 1e-9)
        resid = ort(x[None])[0] - (np.dot(m["slope"], x) + m["intercept"])
        assert abs(resid - m["U"][0]) > 0


def _one_line(capsys, *needles: str) -> None:
    assert_one_line_error(capsys.readouterr().err, "reach", *needles, fix=False)


def test_certify_bad_system_is_one_line(tmp_path, capsys):
    assert main(["certify", str(tmp_path / "r"), "--system", "pendulum", "--no-progress"]) == 2
    _one_line(capsys, "unknown system 'pendulum'")
    assert not (tmp_path / "r").exists()


@needs_onnx
def test_certify_network_outside_the_contract_is_one_line(tmp_path, capsys):
    from tests.reach.conftest import write_controller

    two_out = write_controller(tmp_path / "two.onnx", n_inputs=2, n_outputs=2)
    nets = [(two_out, "2 inputs and 2 outputs")]
    taxi = SHARED / "taxinet" / "AllInOne.onnx"
    if taxi.exists():
        nets.append((taxi, "4 inputs and 1 outputs"))
    for net, needle in nets:
        run = tmp_path / net.stem
        assert main(["certify", str(run), "--system", "single_pendulum", "--network",
                     str(net), "--grid", GRID, "--no-progress"]) == 2
        _one_line(capsys, needle, "needs 2 inputs and 1 output")
        assert not run.exists()                          # nothing written before the error


def test_certify_reachable_needs_a_time_property(tmp_path, tiny_onnx, capsys):
    assert main(["certify", str(tmp_path / "r"), "--network", str(tiny_onnx), "--grid", "8x8",
                 "--cells", "reachable", "--no-progress"]) == 2
    _one_line(capsys, "needs a system with a time-window property")
    assert not (tmp_path / "r").exists()


@needs_onnx
@pytest.mark.slow
def test_blind_falsifier_rounds_close_the_verified_graph_and_prove_nothing(certified,
                                                                          monkeypatch, capsys,
                                                                          tmp_path):
    """Planted: a falsifier that finds nothing. Certify then spends proofs: rounds until the
    verified graph is closed (every successor of a reached cell computed), and the property,
    violated in truth, must still not come out proven from the sound sets. (On its own copy of
    the run: the blind falsification it stores is seen by no other test.)"""
    import reach.results.property as prop_report
    from reach.base.cells import cell_numbers, models_by_cell

    def blind(system, network_path, period_s, options=None, run_dir=None):
        return {"counterexample": None, "best_start": [1.0, 0.0], "best_margin": 0.0,
                "simulations": 0, "controller": "continuous" if period_s is None else
                f"held every {period_s:g} s", "period_s": period_s}

    monkeypatch.setattr(prop_report, "falsify_for_run", blind)
    run = Path(shutil.copytree(certified[0], tmp_path / "cert"))
    stages, out = _certify(run)
    assert "no proof is spent" not in out and "round 1" in out
    assert stages[0].computed > 0                     # the verified successors reach new cells
    last_round = max(int(s.split(":")[0].split()[1]) for s in out.splitlines()
                     if s.startswith("round "))
    assert last_round < 10                            # closed before --max-rounds
    with RunStore.open(str(run)) as st:
        models = models_by_cell(st.cells(st.meta()["options_hash"]))
    # closed: S_0 = the cells of the initial box, S_{k+1} = every stored or verified successor
    # of S_k; the steps meeting [0, 1 s] (k < 10 at 0.1 s) are all computed
    from reach.systems import single_pendulum
    system = single_pendulum((11, 9))
    frontier = set(system.grid.cells_touching(
        np.asarray(system.time_property.initial_box))[0])
    for _ in range(10):
        assert frontier <= set(models), sorted(frontier - set(models))[:5]
        frontier = {s for k in frontier for s in cell_numbers(
            models[k]["successors"] + (models[k].get("verified_successors") or []))}
    assert main(["summary", str(run), "--json"]) == 0
    p = json.loads(capsys.readouterr().out)["property"]
    assert p["answer"] != "proven" and not p["proof"]["holds"]
