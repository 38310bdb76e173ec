"""Verified U from sound per-cell control bounds (`reach verify --u-from-bounds`).

The tiny ReLU controller of ``test_verify_pass`` on two cells of the 128 x 128 grid: U over γ
from the cells' sound bounds must contain every residual that dense samples, corners and PGD
find; the reach step made with it must contain dense simulations of the true network loop; a γ
without bounds (outside the grid, or a cell missing) claims nothing; the CLI refuses sampled
bounds and resumes.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from reach.engine.proofs.bounded_u import (BoundedUOptions, residual_bounds_from_cells,
                                        residual_bounds_from_lines)
from reach.engine.proofs.bounded_u_step import verify_cell_from_bounds, verify_cells_from_bounds
from reach.base.options import ControlBoundsOptions
from reach.engine.bounds.control_bounds import compute_control_bounds, network_bounder
from reach.engine.abstraction.network_eval import NetworkEvaluator
from reach.engine.reach_step.reachability import ReachOptions
from reach.base.verdicts import VerifiedStatus
from reach.cli.main import main
from reach.store.run_store import RunStore
from tests.reach.test_verify_pass import (CELLS, _residual_extremes, _rk4, _setup,  # noqa: F401
                                          small_run, small_run_base)


def _gamma_cells(system, models, grow: float = 1.0) -> list[int]:
    """Cells that the γ of the models touch, each γ scaled by ``grow`` about its centre."""
    cells: set[int] = set()
    for m in models.values():
        g = np.asarray(m["gamma"])
        mid, half = g.mean(axis=1), 0.5 * grow * (g[:, 1] - g[:, 0])
        cells |= set(system.grid.cells_touching(np.stack([mid - half, mid + half], 1))[0])
    return sorted(cells)


@pytest.fixture(scope="module")
def sound_bounds(small_run_base):
    """Sound control bounds (and lines) of every cell the two γ, grown by half, touch (room
    for retries)."""
    system, net, models = _setup(small_run_base)
    cells = _gamma_cells(system, models, grow=1.5)
    b = compute_control_bounds(system, NetworkEvaluator(net), np.array(cells),
                               ControlBoundsOptions(max_boxes_per_cell=200),
                               network_bounder(net))
    assert b.sound and b.lines is not None
    return b


@pytest.fixture(scope="module")
def cell_bounds(sound_bounds):
    """cell -> sound constant [φ_lo, φ_hi]."""
    b = sound_bounds
    return {int(k): (float(lo), float(hi)) for k, lo, hi in zip(b.cells, b.lo, b.hi)}


@pytest.fixture(scope="module")
def cell_lines(sound_bounds):
    """cell -> sound (lower, upper) lines."""
    return sound_bounds.lines.as_map()


def test_u_from_cell_bounds_contains_network_residual(small_run, cell_bounds):
    system, net, models = _setup(small_run)
    rng = np.random.default_rng(0)
    for m in models.values():
        u = residual_bounds_from_cells(system, np.asarray(m["gamma"]), np.asarray(m["slope"]),
                                       m["intercept"], cell_bounds)
        assert u is not None
        lo, hi = _residual_extremes(system, net, m, rng)
        assert u[0] <= lo and hi <= u[1], (u, lo, hi)
        # not vacuous: within a few degrees of what the network does on γ
        assert u[1] - u[0] < (hi - lo) + 5.0


def test_missing_bounds_or_gamma_off_grid_claims_nothing(small_run, cell_bounds):
    system, _, models = _setup(small_run)
    m = models[CELLS[0]]
    gamma, a, b = np.asarray(m["gamma"]), np.asarray(m["slope"]), m["intercept"]
    some = _gamma_cells(system, {0: m})[0]
    partial = {k: v for k, v in cell_bounds.items() if k != some}
    assert residual_bounds_from_cells(system, gamma, a, b, partial) is None
    off = gamma + np.array([[0.0, 0.0], [0.0, 40.0]])           # θ beyond 30 deg
    assert residual_bounds_from_cells(system, off, a, b, cell_bounds) is None
    r = verify_cell_from_bounds(system, CELLS[0], m, partial, ReachOptions())
    assert r.status is VerifiedStatus.UNDECIDED and r.verified_U is None
    assert r.fields("h")["verified_leaves_grid"] is True


def test_u_from_lines_contains_network_residual_and_is_inside_the_constant_u(
        small_run, cell_bounds, cell_lines):
    system, net, models = _setup(small_run)
    rng = np.random.default_rng(0)
    for m in models.values():
        args = (system, np.asarray(m["gamma"]), np.asarray(m["slope"]), m["intercept"])
        u = residual_bounds_from_lines(*args, cell_lines, cell_bounds)
        u_c = residual_bounds_from_cells(*args, cell_bounds)
        lo, hi = _residual_extremes(system, net, m, rng)
        assert u[0] <= lo and hi <= u[1], (u, lo, hi)
        assert u_c[0] <= u[0] and u[1] <= u_c[1]
        u_only = residual_bounds_from_lines(*args, cell_lines)     # the lines alone
        assert u_only[0] <= lo and hi <= u_only[1]


def test_cells_reached_together_end_as_each_one_alone(small_run, cell_bounds, cell_lines):
    # the task's cells share one batched reach step per round; which cells share it must not
    # change any outcome beyond float rounding of the sets
    system, _, models = _setup(small_run)
    items = list(models.items())
    opts = BoundedUOptions(gamma_retries=2)
    together = verify_cells_from_bounds(system, items, cell_bounds, ReachOptions(), opts,
                                        lines=cell_lines)
    assert [r.k for r in together] == [k for k, _ in items]
    for r, (k, m) in zip(together, items):
        alone = verify_cell_from_bounds(system, k, m, cell_bounds, ReachOptions(), opts,
                                        lines=cell_lines)
        assert (r.status, r.reason, r.proof, r.rounds, r.successors, r.leaves_grid) == \
            (alone.status, alone.reason, alone.proof, alone.rounds, alone.successors,
             alone.leaves_grid)
        assert r.verified_U == alone.verified_U and r.gamma == alone.gamma
        if r.reach is not None:
            assert np.allclose(r.reach.final_box, alone.reach.final_box, rtol=0, atol=1e-9)


@pytest.mark.parametrize("with_lines", [False, True])
def test_reach_with_bounded_u_contains_network_simulations(small_run, cell_bounds, cell_lines,
                                                           with_lines):
    system, net, models = _setup(small_run)
    rng = np.random.default_rng(2)
    c = system.contract
    for k, m in models.items():
        r = verify_cell_from_bounds(system, k, m, cell_bounds, ReachOptions(),
                                    BoundedUOptions(gamma_retries=2),
                                    lines=cell_lines if with_lines else None)
        assert r.status is VerifiedStatus.VERIFIED, r
        f = r.fields("h")
        assert f["verified_proof"] == ("cell-lines" if with_lines else "cell-bounds")
        assert f["verified_reason"] == ("leaves_grid" if r.leaves_grid else "certified")
        if r.reach is None:              # sampled U contained the proven one: stored step kept
            assert r.verified_U == m["U"] and r.successors == [
                int(s.split("_")[1]) for s in m["successors"]]
            continue
        ivals, final = np.asarray(r.reach.interval_boxes), np.asarray(r.reach.final_box)
        box = np.asarray(m["box"])
        n, steps = 300, 100
        x = box[:, 0] + rng.random((n, 2)) * (box[:, 1] - box[:, 0])
        dt = system.step_s / steps
        for i in range(steps):
            z = rng.uniform(-0.8, 0.8, size=(n, 2))             # fresh latents per step
            x = _rk4(system.plant.f, x, lambda s: net.evaluate(c.network_input(s, z))[:, 0], dt)
            inside = np.all((x >= ivals[i][:, 0] - 1e-9) & (x <= ivals[i][:, 1] + 1e-9), 1)
            assert inside.all(), (k, i)
        assert np.all((x >= final[:, 0] - 1e-9) & (x <= final[:, 1] + 1e-9))
        for p in x:
            assert any(np.all((p >= system.grid.box(s)[:, 0]) & (p <= system.grid.box(s)[:, 1]))
                       for s in r.successors) or r.leaves_grid


def test_cli_refuses_sampled_bounds_then_verifies_and_resumes(small_run, tmp_path, capsys):
    system, net, models = _setup(small_run)
    spec = ",".join(str(k) for k in _gamma_cells(system, models, grow=1.5))
    with RunStore.open(small_run) as st:
        net_path = st.meta()["network"]
    sampled, sound = str(tmp_path / "sampled"), str(tmp_path / "sound")
    base = ["run", "--network", net_path, "--hz", "1", "--cells", spec, "--no-progress"]
    assert main(base + ["--out", sampled, "--control-bounds", "sampled"]) == 0
    assert main(base + ["--out", sound, "--cb-max-boxes", "200"]) == 0
    capsys.readouterr()
    assert main(["verify", small_run, "--u-from-bounds", sampled]) != 0
    err = capsys.readouterr().err
    assert "SOUND control bounds" in err and "Traceback" not in err
    assert main(["verify", small_run, "--u-from-bounds", sound, "--no-progress"]) == 0
    assert f"{len(CELLS)} cells verified" in capsys.readouterr().out
    with RunStore.open(small_run) as st:
        m = st.cell(CELLS[0])
    assert m["verified_method"] == "cell-bounds" and m["verified_status"] == "verified"
    assert main(["verify", small_run, "--u-from-bounds", sound, "--no-progress"]) == 0
    assert f"0 cells verified, {len(CELLS)} already done" in capsys.readouterr().out


def test_several_bounds_runs_are_intersected_and_a_disjoint_pair_refused(small_run, tmp_path,
                                                                        capsys):
    """--u-from-bounds twice: per-cell intersection (sound when each is); disjoint = error."""
    from checker.errors import InputError
    from reach.store.bounds import load_sound_bounds, merge_sound_bounds

    system, net, models = _setup(small_run)
    cells = _gamma_cells(system, models, grow=1.5)
    with RunStore.open(small_run) as st:
        meta = st.meta()
    coarse, fine = str(tmp_path / "coarse"), str(tmp_path / "fine")
    base = ["run", "--network", meta["network"], "--hz", "1", "--no-progress"]
    assert main(base + ["--cells", ",".join(map(str, cells)), "--out", coarse,
                        "--cb-max-boxes", "1"]) == 0          # root box only: loose
    half = cells[: len(cells) // 2]
    assert main(base + ["--cells", ",".join(map(str, half)), "--out", fine,
                        "--cb-max-boxes", "400"]) == 0
    a, _ = load_sound_bounds(coarse, meta)
    b, _ = load_sound_bounds(fine, meta)
    merged, digest = merge_sound_bounds([coarse, fine], meta)
    assert "+" in digest and set(merged) == set(a)
    for k in cells:
        want = (max(a[k][0], b[k][0]), min(a[k][1], b[k][1])) if k in b else a[k]
        assert merged[k] == want
    assert any(merged[k][1] - merged[k][0] < a[k][1] - a[k][0] for k in half)   # it tightened
    rng = np.random.default_rng(9)             # and stays sound: dense network values inside
    for k in half:
        box = system.contract.input_box(system.grid.box(k))
        y = net.evaluate(rng.uniform(box[:, 0], box[:, 1], (4000, box.shape[0])))[:, 0]
        assert merged[k][0] <= y.min() and y.max() <= merged[k][1]
    capsys.readouterr()
    assert main(["verify", small_run, "--u-from-bounds", coarse, "--u-from-bounds", fine,
                 "--no-progress"]) == 0
    assert f"{len(CELLS)} cells verified" in capsys.readouterr().out
    k = half[0]
    with RunStore.open(fine) as st:
        st.update_cell(k, control_bounds=[a[k][1] + 1.0, a[k][1] + 2.0])   # not sound
    with pytest.raises(InputError, match=f"cell_{k}"):
        merge_sound_bounds([coarse, fine], meta)


def test_gamma_across_the_grid_edge_is_clipped_not_undecided():
    """A γ crossing θ = 30 deg: clipped to the grid it is decided either way.

    Control φ = b ± 0.5 on every cell (the bounds), model φ = b, the third θ row from the top
    (on the top row the first time-interval set pokes past 30 deg already). Steering down
    (b = -5 deg: θ̇ ≈ -5 deg/s) the sets stay inside the grid: verified, successors inside and
    below the start. Steering up (b = +5) they reach past θ = 30: unsafe (leaves the grid), found
    without using the growth budget. Unclipped, the same γ is undecided (no bounds off the grid).
    """
    from reach.systems.registry import build_system

    system = build_system("taxinet", (128, 128))
    grid = system.grid
    k = grid.flat_of((64, 125))
    box = grid.box(k)
    gamma = np.array([[box[0, 0] - 0.5, box[0, 1] + 3.5], [box[1, 0] - 7.0, 31.0]])
    for b, verified in ((-5.0, True), (5.0, False)):
        bounds = {c: (b - 0.5, b + 0.5) for c in range(grid.n_cells)}
        model = {"status": "ok", "leaves_grid": False, "slope": [0.0, 0.0], "intercept": b,
                 "gamma": gamma.tolist(), "U": [-0.1, 0.1], "box": box.tolist(),
                 "successors": []}
        off = verify_cell_from_bounds(system, k, model, bounds, ReachOptions(),
                                      BoundedUOptions(gamma_retries=8, clip_to_grid=False))
        assert off.status is VerifiedStatus.UNDECIDED
        r = verify_cell_from_bounds(system, k, model, bounds, ReachOptions(),
                                    BoundedUOptions(gamma_retries=8))
        assert r.verified_U is not None and r.verified_U[0] <= -0.5 and r.verified_U[1] >= 0.5
        if verified:
            assert r.status is VerifiedStatus.VERIFIED and not r.leaves_grid and r.successors
            rows = [grid.index_of(s)[1] for s in r.successors]
            assert max(rows) < 125 and min(rows) > 100
            region = np.asarray(r.reach.interval_boxes)
            assert region[:, 1, 1].max() <= 30.0          # every set inside γ ∩ grid
        else:
            assert r.status is VerifiedStatus.VERIFIED_UNRESOLVED and r.leaves_grid
            assert r.rounds < 9                           # stopped at the edge, not at the budget


def test_loose_cells_lists_the_cells_that_widen_u_and_those_without_bounds():
    from reach.engine.proofs.bounded_u import loose_cells
    from reach.systems.registry import build_system

    system = build_system("taxinet", (128, 128))
    grid = system.grid
    gamma = np.array([[0.1, 0.5], [0.2, 1.5]])
    cells, _ = grid.cells_touching(gamma)
    seen = {k: (-1.0, 1.0) for k in cells}
    bounds = {k: (-1.05, 1.05) for k in cells}           # within the margin everywhere
    slope, b = np.array([0.3, -0.2]), 0.1
    assert loose_cells(system, gamma, slope, b, bounds, seen, 0.1) == []
    bounds[cells[2]] = (-1.05, 2.0)                      # 0.95 deg above the seen hull
    bounds[cells[3]] = (-1.6, 1.0)                       # 0.6 deg below it
    assert loose_cells(system, gamma, slope, b, bounds, seen, 0.1) == sorted(cells[2:4])
    assert loose_cells(system, gamma, slope, b, bounds, seen, 0.7) == [cells[2]]
    del bounds[cells[0]]                                 # no bounds: must be computed first
    assert loose_cells(system, gamma, slope, b, bounds, seen, 1.0) == [cells[0]]


def _root_bounds_and_copy(small_run, tmp_path):
    """(system, a root-box-only bounds run over the γ cells, a copy of the run to verify).

    The run keeps constant bounds only (its lines removed) and skips the alpha pass on its root
    boxes: with either, root boxes of this nearly linear controller are tight enough to verify,
    and these tests need cells the bounds leave unresolved."""
    system, _, models = _setup(small_run)
    cells = _gamma_cells(system, models, grow=1.5)
    with RunStore.open(small_run) as st:
        meta = st.meta()
    coarse = str(tmp_path / "coarse")
    assert main(["run", "--network", meta["network"], "--hz", "1", "--no-progress", "--cells",
                 ",".join(map(str, cells)), "--out", coarse, "--cb-max-boxes", "1",
                 "--cb-alpha-leaves", "0"]) == 0
    with RunStore.open(coarse) as st:
        for k in cells:
            st.update_cell(k, control_lines=None)
    vu = str(tmp_path / "vu")
    shutil.copytree(small_run, vu)
    return system, coarse, vu


def test_refine_list_cli_names_cells_of_the_unresolved_regions(small_run, tmp_path, capsys):
    """Root-box bounds and no γ growth leave the two cells unresolved; the list names cells
    of their stored regions, is written atomically, and a bad margin is a one-line error."""
    system, coarse, vu = _root_bounds_and_copy(small_run, tmp_path)
    assert main(["verify", vu, "--u-from-bounds", coarse, "--gamma-retries", "0",
                 "--no-progress"]) == 0
    with RunStore.open(vu) as st:
        got = [st.cell(k) for k in CELLS]
    assert all(m["verified_status"] == "verified_unresolved" for m in got)
    region_cells = set()
    for m in got:
        region_cells |= set(system.grid.cells_touching(np.asarray(m["verified_gamma"]))[0])
    capsys.readouterr()
    out = str(tmp_path / "refine.txt")
    assert main(["refine-list", vu, "--u-from-bounds", coarse, "--out", out, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    listed = [int(v) for v in Path(out).read_text().strip().split(",")]
    assert rep["unresolved"] == 2 and rep["list"] == listed and listed
    assert set(listed) <= region_cells
    assert main(["refine-list", vu, "--u-from-bounds", coarse, "--margin", "nan"]) == 2
    err = capsys.readouterr().err
    assert "--margin" in err and "Traceback" not in err


def test_checker_fallback_takes_the_cells_the_bounds_left_and_a_rerun_keeps_them(
        small_run, tmp_path, capsys):
    """--checker-fallback: cells left verified_unresolved by root-box bounds go to the checker,
    which proves U over γ directly; rerunning keeps the checker's fields (neither pass redoes
    them); the flag without --u-from-bounds is a one-line error."""
    _, coarse, vu = _root_bounds_and_copy(small_run, tmp_path)
    cmd = ["verify", vu, "--u-from-bounds", coarse, "--gamma-retries", "0", "--checker-fallback",
           "--no-progress", "--json"]
    capsys.readouterr()
    assert main(cmd) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["cell_bounds"]["counts"]["verified_unresolved"] == len(CELLS)
    assert rep["checker_fallback"]["computed"] == len(CELLS)
    with RunStore.open(vu) as st:
        got = [st.cell(k) for k in CELLS]
    assert all(m["verified_method"] == "checker" for m in got)
    assert all(m["verified_status"] == "verified" for m in got)
    assert main(cmd) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["cell_bounds"]["computed"] == 0 and rep["checker_fallback"]["computed"] == 0
    assert rep["checker_fallback"]["skipped"] == len(CELLS)
    assert main(["verify", vu, "--checker-fallback", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--u-from-bounds" in err and "Traceback" not in err


def test_edge_cell_with_clipped_gamma_contains_network_simulations(small_run, tmp_path):
    """The tiny controller on a cell two rows under θ = 30 deg, whose γ crosses the edge: with γ
    clipped to the grid and U from the sound bounds of the cells of γ ∩ grid, dense simulations
    of the network loop (fresh latents per step) stay inside every computed set, and every set
    lies in γ ∩ grid."""
    from reach.engine.proofs.bounded_u import clip_to_grid
    from reach.base.options import PipelineOptions
    from reach.passes.scaffold import RunRequest
    from reach.passes.analysis import run

    system, net, _ = _setup(small_run)
    with RunStore.open(small_run) as st:
        net_path = st.meta()["network"]
    grid, c = system.grid, system.contract
    k = grid.flat_of((64, 125))
    out = str(tmp_path / "edge")
    run(RunRequest(network_path=net_path, run_dir=out, cells=[k]),
        PipelineOptions(n_sims=40, n_regression=2000), ReachOptions(), progress=False)
    with RunStore.open(out) as st:
        m = st.cell(k)
    gamma = np.asarray(m["gamma"])
    assert gamma[1, 1] > 30.0                              # the case: γ crosses the edge
    region = clip_to_grid(grid, gamma)
    # bounds for the cells of a generous region (γ may grow), computed soundly
    grown = np.stack([region[:, 0] - 0.5 * (region[:, 1] - region[:, 0]),
                      region[:, 1] + 0.5 * (region[:, 1] - region[:, 0])], axis=1)
    cells = grid.cells_touching(clip_to_grid(grid, grown))[0]
    b = compute_control_bounds(system, NetworkEvaluator(net), np.array(cells),
                               ControlBoundsOptions(max_boxes_per_cell=100), network_bounder(net))
    bounds = {int(q): (float(lo), float(hi)) for q, lo, hi in zip(b.cells, b.lo, b.hi)}
    r = verify_cell_from_bounds(system, k, m, bounds, ReachOptions(),
                                BoundedUOptions(gamma_retries=4))
    assert r.status is VerifiedStatus.VERIFIED and r.gamma is not None
    used = np.asarray(r.gamma)
    assert used[1, 1] <= 30.0
    assert r.reach is not None, "U grew here, so the step was redone with the clipped γ"
    ivals, final = np.asarray(r.reach.interval_boxes), np.asarray(r.reach.final_box)
    assert np.all(ivals[:, :, 0] >= used[:, 0] - 1e-9)
    assert np.all(ivals[:, :, 1] <= used[:, 1] + 1e-9)
    rng = np.random.default_rng(4)
    box = grid.box(k)
    n, steps = 300, 100
    x = box[:, 0] + rng.random((n, 2)) * (box[:, 1] - box[:, 0])
    dt = system.step_s / steps
    for i in range(steps):
        z = rng.uniform(-0.8, 0.8, size=(n, 2))
        x = _rk4(system.plant.f, x, lambda s: net.evaluate(c.network_input(s, z))[:, 0], dt)
        assert np.all((x >= ivals[i][:, 0] - 1e-9) & (x <= ivals[i][:, 1] + 1e-9)), i
    assert np.all((x >= final[:, 0] - 1e-9) & (x <= final[:, 1] + 1e-9))


def test_refit_from_lines_recovers_a_linear_control():
    from reach.engine.proofs.bounded_u import proven_u, refit_from_bounds
    from reach.systems.registry import build_system

    system = build_system("taxinet", (16, 16))
    grid = system.grid
    lines = {k: ([0.3, -0.1, 1.9], [0.3, -0.1, 2.1]) for k in range(grid.n_cells)}
    consts = {k: (-50.0, 50.0) for k in range(grid.n_cells)}
    gamma = np.array([[-3.1, 2.7], [-10.2, 4.9]])
    slope, b = refit_from_bounds(system, gamma, consts, lines)
    assert np.allclose(slope, [0.3, -0.1]) and abs(b - 2.0) < 1e-9
    u, proof = proven_u(system, gamma, slope, b, consts, lines)
    assert proof.value == "cell-lines" and -0.1 - 1e-6 < u[0] <= -0.1 and 0.1 <= u[1] < 0.1 + 1e-6
    # the constant bounds alone: the middle of each cell's interval (0 here)
    slope0, b0 = refit_from_bounds(system, gamma, {k: (-1.0, 1.0) for k in consts})
    assert np.allclose(slope0, 0.0) and abs(b0) < 1e-12


def test_a_gamma_too_small_grows_with_a_refit_and_ends_certified(small_run, cell_bounds,
                                                                 cell_lines):
    """γ = the cell box bloated by a tenth: the reach set leaves it; the pass grows it towards
    the escape, refits the model to the lines, proves U again and ends certified. The final
    U (for the final model) must hold on dense samples of the final γ, and the network loop
    must stay in the new reach sets."""
    system, net, models = _setup(small_run)
    k, m = next(iter(models.items()))
    box = np.asarray(m["box"])
    w = box[:, 1] - box[:, 0]
    small = dict(m, gamma=np.stack([box[:, 0] - 0.1 * w, box[:, 1] + 0.1 * w], 1).tolist(),
                 U=[0.0, 0.0])
    r = verify_cell_from_bounds(system, k, small, cell_bounds, ReachOptions(),
                                BoundedUOptions(gamma_retries=8), lines=cell_lines)
    f = r.fields("h")
    assert r.status is VerifiedStatus.VERIFIED and r.grew and r.rounds > 1, f
    assert f["verified_reason"] == "certified" and f["verified_proof"] == "cell-lines"
    gamma = np.asarray(r.gamma)
    start = np.asarray(small["gamma"])
    assert np.all(gamma[:, 0] <= start[:, 0]) and np.all(gamma[:, 1] >= start[:, 1])
    assert np.any(gamma[:, 0] < start[:, 0]) or np.any(gamma[:, 1] > start[:, 1])
    slope = np.asarray(m["slope"] if f["verified_slope"] is None else f["verified_slope"])
    icpt = float(m["intercept"] if f["verified_intercept"] is None else f["verified_intercept"])
    rng = np.random.default_rng(3)
    c = system.contract
    s = gamma[:, 0] + rng.random((100_000, 2)) * (gamma[:, 1] - gamma[:, 0])
    z = rng.uniform(-0.8, 0.8, (100_000, 2))
    res = net.evaluate(c.network_input(s, z))[:, 0] - (s @ slope + icpt)
    assert r.verified_U[0] <= res.min() and res.max() <= r.verified_U[1]
    ivals = np.asarray(r.reach.interval_boxes)
    x = box[:, 0] + rng.random((300, 2)) * w
    dt = system.step_s / 100
    for i in range(100):
        zz = rng.uniform(-0.8, 0.8, size=(300, 2))
        x = _rk4(system.plant.f, x, lambda q: net.evaluate(c.network_input(q, zz))[:, 0], dt)
        assert np.all((x >= ivals[i][:, 0] - 1e-9) & (x <= ivals[i][:, 1] + 1e-9)), i
