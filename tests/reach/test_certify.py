"""`reach certify`: every cell certified or unsafe with its reason; sound; resumable; idempotent.

The small ReLU controller of ``test_verify_pass`` on an 8 x 8 TaxiNet grid (cells 2.5 m x 7.5 deg,
so the regions are large and every stage has work). The soundness tests try to break the
certified cells: dense and adversarial samples of γ × latents against the proven U (and a planted
U shrunk by 1 % of its width must be caught), and simulations of the *network* loop with the
latents chosen adversarially at every step, which must stay in the proven region and end in the
cell's certified successors.
"""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from reach.base.options import ControlBoundsOptions
from reach.engine.reach_step.reachability import ReachOptions
from reach.base.cells import CellRecord
from reach.results.certified import REASONS, cell_certificate
from reach.certify.workflow import (BOUNDS_DIR, LOOSE_DIR, CertifyOptions, CertifyRequest, _excess,
                           _loosest, certify)
from reach.cli.main import main
from reach.base.options import GammaGrowth, PipelineOptions
from reach.results.summary import run_summary as summarize
from reach.systems.registry import build_system
from reach.systems.inputs import load_controller
from reach.store.run_store import RunStore
from tests.reach.test_verify_pass import _controller, _rk4

GRID = (8, 8)
FAST = PipelineOptions(n_sims=40, n_regression=2000, gamma_growth=GammaGrowth.ESCAPE)
# the tiny network's bounds are tight: a small loose margin and cap exercise stage 2's refinement
OPTIONS = CertifyOptions(checker_timeout_s=10.0, refine_max_boxes=400, loose_margin_deg=0.02,
                         loose_max_cells=6)


@pytest.fixture(scope="module")
def certified_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, list]:
    d = tmp_path_factory.mktemp("certify")
    net = _controller(d / "tiny.onnx")
    req = CertifyRequest(run_dir=str(d / "run"), network_path=str(net), grid_shape=GRID,
                         progress=False)
    stages = certify(req, FAST, ReachOptions(), OPTIONS)
    return req.run_dir, stages


def _models(run_dir: str) -> dict[int, dict]:
    with RunStore.open(run_dir) as st:
        meta = st.meta()
        return {int(m["id"].split("_")[1]): m for m in st.cells(meta["options_hash"])}


def test_every_cell_is_certified_or_has_a_reason(certified_run):
    run_dir, stages = certified_run
    assert [s.name for s in stages][:4] == ["analysis", "bounds", "loose-bounds",
                                            "u-from-bounds"]
    models = _models(run_dir)
    assert len(models) == GRID[0] * GRID[1]
    certs = [cell_certificate(m) for m in models.values()]
    assert all(c[0] == "certified" or c[0] in REASONS for c in certs)
    assert not any(c[0] == "no_proof" for c in certs)        # every stage reached every cell
    assert sum(c[0] == "certified" for c in certs) > 0
    s = summarize(run_dir)["certified"]
    assert s["certified_cells"] == sum(c[0] == "certified" for c in certs)
    assert s["p1"]["complete"]
    assert sum(s["not_certified"].values()) + s["certified_cells"] == len(models)
    # the bounds stage is a complete 1 Hz baseline run beside it
    with RunStore.open(str(Path(run_dir) / BOUNDS_DIR)) as st:
        assert st.meta()["hz"] == 1.0 and st.n_cells() == len(models)


def test_the_loosest_cells_are_refined_before_u_and_prove_it(certified_run):
    # stage 2's second half: the cells whose first bounds exceed the values seen there by more
    # than the margin, loosest first, get the refine budget; U is then proven from both runs
    run_dir, stages = certified_run
    loose = next(s for s in stages if s.name == "loose-bounds")
    req = CertifyRequest(run_dir=run_dir, network_path="", grid_shape=GRID)
    excess = _excess(req, [str(Path(run_dir) / BOUNDS_DIR)])
    over = [k for k, e in excess.items() if e > OPTIONS.loose_margin_deg]
    assert len(over) > OPTIONS.loose_max_cells, "too few loose cells: the cap is not exercised"
    want = sorted(sorted(over, key=lambda k: (-excess[k], k))[:OPTIONS.loose_max_cells])
    assert loose.computed == len(want) == loose.detail["loose_cells"]
    with RunStore.open(str(Path(run_dir) / LOOSE_DIR)) as st:
        held = {int(m["id"].split("_")[1]): m for m in st.cells(st.meta()["options_hash"])}
        assert st.meta()["options"]["control_bounds"]["max_boxes_per_cell"] == \
            OPTIONS.refine_max_boxes
    # the first pass runs at certify's own budget, not at the (larger) bounds default: the
    # loose pass above is where certify spends more
    with RunStore.open(str(Path(run_dir) / BOUNDS_DIR)) as st:
        assert st.meta()["options"]["control_bounds"]["max_boxes_per_cell"] == \
            OPTIONS.max_boxes == 250 < ControlBoundsOptions().max_boxes_per_cell
    assert sorted(held) == want
    # tighter where it was loose: the refined bounds lie inside the first ones' on most cells
    first = _models(str(Path(run_dir) / BOUNDS_DIR))
    narrower = sum(np.diff(held[k]["control_bounds"])[0] < np.diff(first[k]["control_bounds"])[0]
                   for k in want)
    assert narrower >= len(want) // 2
    # the cap takes the loosest first, ties by id, and keeps what the run already holds
    top = _loosest(excess, over, 2, str(Path(run_dir) / "nothing-here"))
    assert top == sorted(sorted(over, key=lambda k: (-excess[k], k))[:2])
    assert _loosest(excess, over, 1, str(Path(run_dir) / LOOSE_DIR)) == want
    proofs = _meta(run_dir)["certify"]["proofs"]
    assert "cell bounds, loosest refined" in proofs.values()
    used = {m.get("verified_hash") for m in _models(run_dir).values()
            if m.get("verified_method") == "cell-bounds"}
    assert any(proofs.get(h) == "cell bounds, loosest refined" for h in used)


def _meta(run_dir: str) -> dict:
    with RunStore.open(run_dir) as st:
        return st.meta()


def test_rerun_computes_nothing_and_changes_nothing(certified_run):
    run_dir, _ = certified_run
    before = _models(run_dir)
    with RunStore.open(run_dir) as st:
        net = st.meta()["network"]
    again = certify(CertifyRequest(run_dir=run_dir, network_path=net, grid_shape=GRID,
                                   progress=False), FAST, ReachOptions(), OPTIONS)
    assert all(s.computed == 0 for s in again), [(s.name, s.computed) for s in again]
    assert _models(run_dir) == before


def _certified(run_dir: str):
    with RunStore.open(run_dir) as st:
        meta = st.meta()
    system = build_system(meta["system"], tuple(meta["grid"]))
    net = load_controller(meta["network"], system)
    cells = {k: m for k, m in _models(run_dir).items() if cell_certificate(m)[0] == "certified"}
    return system, net, cells


def _residuals(system, net, m: dict, rng, n: int) -> np.ndarray:
    """Network minus the linear model at n samples of γ × latents plus all corners."""
    c = system.contract
    region = np.asarray(m.get("verified_gamma") or m["gamma"], dtype=float)
    region = np.stack([np.maximum(region[:, 0], system.grid.low),
                       np.minimum(region[:, 1], system.grid.high)], axis=1)
    s = region[:, 0] + rng.random((n, 2)) * (region[:, 1] - region[:, 0])
    z = rng.uniform(c.latent_low, c.latent_high, size=(n, c.n_latent))
    corners = (np.arange(16)[:, None] >> np.arange(4)[None]) & 1
    full = np.concatenate([np.stack([c.latent_low, c.latent_high], 1), region])
    xc = np.where(corners == 1, full[:, 1], full[:, 0])
    s, z = np.concatenate([s, xc[:, 2:]]), np.concatenate([z, xc[:, :2]])
    phi = net.evaluate(c.network_input(s, z))[:, 0]
    slope = m["slope"] if m.get("verified_slope") is None else m["verified_slope"]
    b = m["intercept"] if m.get("verified_intercept") is None else m["verified_intercept"]
    return phi - (s @ np.asarray(slope) + b)


def test_proven_u_contains_dense_residuals_and_a_shrunk_u_is_caught(certified_run):
    run_dir, _ = certified_run
    system, net, cells = _certified(run_dir)
    rng = np.random.default_rng(0)
    caught = 0
    for m in cells.values():
        res = _residuals(system, net, m, rng, 20_000)
        lo, hi = m["verified_U"]
        assert lo <= res.min() and res.max() <= hi, (m["id"], m["verified_U"], res.min(),
                                                     res.max())
        # planted bug: the proven U shrunk by 1 % of its width at each end. The samples must break
        # it on many cells, or this check could not see a U that is slightly too narrow (a
        # shrink inside the residuals seen would be caught by construction, so it is not used).
        w = hi - lo
        caught += bool(res.min() < lo + 0.01 * w or res.max() > hi - 0.01 * w)
    assert caught >= len(cells) // 4, (caught, len(cells))


def test_network_loop_with_adversarial_latents_ends_in_certified_successors(certified_run):
    """From random starts in certified cells, the ONNX loop with the latents at the corner that
    pushes φ hardest up (half the runs) or down (the other half) at every step stays in the
    proven region and ends in one of the cell's verified successors."""
    run_dir, _ = certified_run
    system, net, cells = _certified(run_dir)
    rng = np.random.default_rng(1)
    for k in sorted(cells)[:6]:
        m = cells[k]
        x = _adversarial_loop(system, net, k, [m.get("verified_gamma") or m["gamma"]], rng)
        assert _ends_in(system, x, m["verified_successors"]), m["id"]


def _adversarial_loop(system, net, k: int, regions: list, rng, n: int = 64,
                      steps: int = 100) -> np.ndarray:
    """End states of the ONNX loop over one step from ``n`` random starts in cell ``k``, the
    latents at the corner pushing φ hardest up (half the runs) or down at every step; asserts
    that every state stays inside every region given (each proof's γ)."""
    c = system.contract
    corners = np.array([[a, b] for a in c.latent_low[:1] + c.latent_high[:1]
                        for b in c.latent_low[1:] + c.latent_high[1:]])
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)

    def control(s: np.ndarray) -> np.ndarray:
        vals = np.stack([net.evaluate(c.network_input(s, np.repeat(z[None], len(s), 0)))[:, 0]
                         for z in corners], axis=1)
        return np.where(sign > 0, vals.max(axis=1), vals.min(axis=1))

    box = system.grid.box(k)
    x = box[:, 0] + rng.random((n, 2)) * (box[:, 1] - box[:, 0])
    dt = system.step_s / steps
    for _ in range(steps):
        x = _rk4(system.plant.f, x, control, dt)
        for region in map(np.asarray, regions):
            assert np.all((x >= region[:, 0] - 1e-9) & (x <= region[:, 1] + 1e-9)), k
    return x


def _ends_in(system, x: np.ndarray, successors: list[str]) -> bool:
    """Whether every end state lies in (the closed box of) one of the successor cells."""
    succ = [int(s.split("_")[1]) for s in successors]
    return all(any(np.all((p >= system.grid.box(q)[:, 0] - 1e-9) &
                          (p <= system.grid.box(q)[:, 1] + 1e-9)) for q in succ) for p in x)


def test_cli_summary_leads_with_certified_and_refuses_another_network(certified_run, tmp_path,
                                                                       capsys):
    run_dir, _ = certified_run
    assert main(["summary", run_dir]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith("P1 certified:") and "unsound" in out[1]
    assert any(line.startswith("P1 (sampled U, unsound)") for line in out)
    assert main(["summary", run_dir, "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert set(s["certified"]["not_certified"]) == set(REASONS)
    other = _controller(tmp_path / "other.onnx", seed=5)
    assert main(["certify", run_dir, "--network", str(other), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "another network" in err and "Traceback" not in err and err.count("\n") == 1
    assert main(["certify", run_dir, "--grid", "4x4", "--no-progress"]) == 2
    assert "grid 8x8" in capsys.readouterr().err


def test_block_side_reaches_the_bounds_run_and_another_one_is_refused(certified_run):
    """--block-side is an option of the bounds run: resuming with another one names it."""
    import dataclasses

    from checker.errors import InputError

    run_dir, _ = certified_run
    with pytest.raises(InputError, match="block") as err:
        CertifyOptions(block_side=0)
    assert "--block-side" in str(err.value)
    req = CertifyRequest(run_dir=run_dir, network_path=str(Path(run_dir).parent / "tiny.onnx"),
                         grid_shape=GRID, progress=False)
    with pytest.raises(InputError, match="cb-block-side") as err:
        certify(req, FAST, ReachOptions(), dataclasses.replace(OPTIONS, block_side=1))
    assert "--recompute" in str(err.value)
    assert len(_models(run_dir)) == GRID[0] * GRID[1]      # nothing half-written


# -- stage 6: the checker's re-bloat on the cells that cost P1 --------------------------------
def _u_holds(system, net, m: dict, rng) -> bool:
    """Whether dense samples of γ × latents (and the corners) stay inside the cell's chosen U."""
    res = _residuals(system, net, m, rng, 20_000)
    lo, hi = m["verified_U"]
    return bool(lo <= res.min() and res.max() <= hi)


def test_tightened_cells_use_the_checkers_proven_u_and_the_budget_holds(certified_run, tmp_path,
                                                                         monkeypatch):
    """The 8 x 8 run's P1 is 0 in both graphs (no gap), so the roots are planted: the certified
    cells whose *sampled* U dense samples break, the first one's bounds proof made undecided.
    Each tried cell must then hold the checker's
    proof (recomputed here independently), use it only in place of a worse one, keep the other
    proof, pass the dense residual check with the U it uses; taking the sampled U without a
    proof must fail that check. A second call computes nothing; the budget counts every call."""
    import shutil

    from checker.options import VerifyOptions
    from reach.passes import tighten
    from reach.graph.p1_gap import P1Gap
    from reach.engine.proofs.verified_step import VerifyPassOptions, verify_cell

    run = str(tmp_path / "run")
    shutil.copytree(certified_run[0], run)
    system, net, cells = _certified(run)
    rng = np.random.default_rng(2)
    broken = [k for k, m in sorted(cells.items())
              if not _u_holds(system, net, {**m, "verified_U": m["U"], "verified_gamma": None,
                                            "verified_slope": None, "verified_intercept": None},
                              rng)]
    assert len(broken) >= 3, broken
    roots = broken[:3]
    # the first one as a bounds proof that failed (``undecided``): its checker proof must replace it
    with RunStore.open(run) as st:
        st.update_cell(roots[0], verified_status="undecided", verified_U=None,
                       verified_successors=[], verified_leaves_grid=True)
    monkeypatch.setattr(tighten, "p1_gap", lambda s, c: P1Gap(frozenset(roots), list(roots), 0, 0))
    vo, po = VerifyOptions(timeout_s=10.0), VerifyPassOptions()
    before = _models(run)
    rep = tighten.tighten_run(run, 2, vo, po, progress=False)
    assert (rep.tried, rep.earlier, rep.roots_left) == (2, 0, 1), rep
    after = _models(run)
    assert after[roots[2]] == before[roots[2]]                 # past the budget: untouched
    with RunStore.open(run) as st:
        reach_options = ReachOptions(**st.meta().get("reach_options", {}))
    used, both = [], []
    for k in roots[:2]:
        rec = after[k]["tighten"]
        own = tighten.verified_fields(after[k])
        checker = own if rec["used"] == "checker" else rec["checker"]
        alone = verify_cell(system, net, k, before[k], vo, reach_options, po)
        assert checker["verified_U"] == alone.verified_U and checker["verified_grew"]
        assert checker["verified_method"] == "checker"
        assert sorted(checker["verified_successors"]) == sorted(
            {**alone.fields("x")}["verified_successors"])
        if rec["used"] == "checker":
            assert rec["replaced"] == tighten.verified_fields(before[k])
            used.append(k)
        elif rec["used"] == "both":
            cell = rec["cell"]
            assert cell == tighten.verified_fields(before[k])
            assert own["verified_method"] == f"{cell['verified_proof']}+checker"
            shared = set(cell["verified_successors"]) & set(checker["verified_successors"])
            assert sorted(own["verified_successors"]) == sorted(shared)
            # the ONNX loop obeys both proofs at once: inside both regions, ending in the
            # intersection; dropping a cell it ends in from the intersection is caught
            x = _adversarial_loop(system, net, k, [cell["verified_gamma"] or before[k]["gamma"],
                                                   checker["verified_gamma"] or before[k]["gamma"]],
                                  rng)
            assert _ends_in(system, x, own["verified_successors"]), k
            hit = [s for s in own["verified_successors"] if _ends_in(system, x[:1], [s])][0]
            assert not _ends_in(system, x, [s for s in own["verified_successors"] if s != hit])
            both.append(k)
        else:
            assert own == tighten.verified_fields(before[k])
        assert _u_holds(system, net, after[k], rng), k
        # planted bug: the cell's sampled U taken as if proven
        assert not _u_holds(system, net, {**after[k], "verified_U": after[k]["U"]}, rng), k
    assert used[:1] == roots[:1], used
    assert both == roots[1:2], both          # the second root's two proofs are both usable
    s = summarize(run)["certified"]
    assert s["tightened"] == {"tried": 2, "use_checker_proof": len(used),
                              "use_both_proofs": len(both)}
    assert sum(n for p, n in s["proofs"].items()
               if p.endswith("(cell-lines+checker)")) == len(both), s["proofs"]
    assert s["proofs"].get("checker", 0) >= len(used)
    again = tighten.tighten_run(run, 2, vo, po, progress=False)
    assert (again.tried, again.earlier) == (0, 2) and _models(run) == after
    # a folder written before proofs were combined (the cell's own proof kept, the checker's in
    # the record) gets the combination on the next call, without checker time
    rec = after[both[0]]["tighten"]
    with RunStore.open(run) as st:
        st.update_records([CellRecord(both[0], {**rec["cell"], "tighten": {
            "hash": rec["hash"], "used": "kept", "checker": rec["checker"]}})])
    old = tighten.tighten_run(run, 2, vo, po, progress=False)
    assert (old.tried, old.combined) == (0, 1) and _models(run) == after
    more = tighten.tighten_run(run, 5, vo, po, progress=False)
    assert (more.tried, more.earlier, more.roots_left) == (1, 2, 0)


# -- stage 6: more proofs from the bounds for the cells that cost P1 --------------------------
def test_sharpened_cells_keep_sound_fewer_successors_and_the_budget_holds(certified_run,
                                                                          tmp_path, monkeypatch):
    """The 8 x 8 run has no P1 gap, so the roots are planted (three certified cells). Each tried
    cell gets a record; its successors only shrink, the network loop with adversarial latents
    from it still ends in them (and leaving out the cell most runs end in is caught), its U,
    region and status are its own proof's; a second call computes nothing, the budget counts
    every call, and the summary names the sharpened proofs."""
    import shutil

    from reach.passes import gap_roots as gap_pass, sharpen
    from reach.graph.p1_gap import P1Gap
    from reach.engine.proofs.sharpen_step import SharpenOptions

    run = str(tmp_path / "run")
    shutil.copytree(certified_run[0], run)
    system, net, cells = _certified(run)
    bounds_runs = [str(Path(run) / d) for d in (BOUNDS_DIR, LOOSE_DIR)
                   if (Path(run) / d).is_dir()]
    # first a cell whose parts do cut a successor (the tiny network's bounds are tight: few do),
    # then the two others with the most successors
    order = sorted(cells, key=lambda k: (-len(cells[k]["verified_successors"]), k))
    from reach.store.bounds import merge_sound_bounds_and_lines
    bounds, lines, _ = merge_sound_bounds_and_lines(bounds_runs, _meta(run), system)
    cut = next(k for k in order if _sharpen_cuts(system, bounds, lines, cells[k]))
    roots = [cut] + [k for k in order if k != cut][:2]
    monkeypatch.setattr(gap_pass, "p1_gap", lambda s, c: P1Gap(frozenset(roots), list(roots), 0, 0))
    before = _models(run)
    rep = sharpen.sharpen_run(run, bounds_runs, 2, SharpenOptions(split=2), progress=False)
    assert (rep.tried, rep.earlier, rep.roots_left, rep.rounds) == (2, 0, 1, 1), rep
    after = _models(run)
    assert after[roots[2]] == before[roots[2]]                 # past the budget: untouched
    rng = np.random.default_rng(5)
    shrunk = 0
    for k in roots[:2]:
        rec = after[k]["sharpen"]
        own, new = set(before[k]["verified_successors"]), set(after[k]["verified_successors"])
        assert new <= own and rec["before"] == len(own) and rec["after"] == len(new)
        assert rec["parts"] == 4 and rec["proofs"] >= 4
        for f in ("verified_U", "verified_gamma", "verified_status", "verified_hash"):
            assert after[k][f] == before[k][f]
        shrunk += new < own
        assert after[k].get("verified_proof", "").endswith("+sharpened") == (new < own)
        x = _adversarial_loop(system, net, k, [after[k]["verified_gamma"] or after[k]["gamma"]],
                              rng)
        assert _ends_in(system, x, sorted(new)), k
        if len(new) > 1:                   # planted bug: the cell most runs end in, left out
            hits = {s: sum(_ends_in(system, x[i:i + 1], [s]) for i in range(len(x)))
                    for s in new}
            top = max(hits, key=hits.get)
            assert not _ends_in(system, x, sorted(new - {top})), k
    assert rep.sharpened == shrunk and shrunk >= 1      # the first root's parts cut
    again = sharpen.sharpen_run(run, bounds_runs, 2, SharpenOptions(split=2), progress=False)
    assert (again.tried, again.earlier) == (0, 2) and _models(run) == after
    more = sharpen.sharpen_run(run, bounds_runs, 5, SharpenOptions(split=2), progress=False)
    assert (more.tried, more.earlier, more.roots_left) == (1, 2, 0)
    s = summarize(run)["certified"]
    assert sum(n for p, n in s["proofs"].items() if "+sharpened" in p) == \
        sum("+sharpened" in str(m.get("verified_proof")) for m in _models(run).values())
    assert s["sharpened"] == {"tried": 3, "fewer_successors": rep.sharpened + more.sharpened}
    # planted bug: sharpened successors disjoint from the cell's own (one proof must be wrong)
    from reach.engine.proofs.sharpen_step import SharpenedCell
    monkeypatch.setattr(sharpen, "sharpen_cells", lambda system, items, *a: [
        (k, SharpenedCell([system.grid.n_cells - 1 - k], 1, 1)) for k, _ in items])
    kept = _models(run)
    with pytest.raises(AssertionError, match="share no cell"):
        sharpen.sharpen_run(run, bounds_runs, 9, SharpenOptions(split=1), progress=False)
    assert _models(run) == kept                                  # nothing of it written


def _sharpen_cuts(system, bounds: dict, lines: dict, m: dict) -> bool:
    """Whether the cell's own model on 2 parts per state, each region shrunk once, leaves it
    fewer successors (a cheap probe for a cell the full sharpening can cut)."""
    from reach.engine.proofs.sharpen_step import SharpenOptions, sharpen_cell

    refit = m.get("verified_slope") is not None
    r = sharpen_cell(system, np.asarray(m["box"]), m.get("verified_gamma") or m["gamma"],
                     m["verified_slope"] if refit else m["slope"],
                     m["verified_intercept"] if refit else m["intercept"], bounds, lines,
                     ReachOptions(), SharpenOptions(split=2, shrinks=1, minimax=False))
    own = {int(s.split("_")[1]) for s in m["verified_successors"]}
    return r is not None and len(own & set(r.successors)) < len(own)


# -- stage 5: the checker on the unresolved cells that can count for P1 ------------------------
def test_checker_stage_tries_only_cells_safe_on_the_sampled_graph(certified_run, tmp_path,
                                                                  monkeypatch):
    """Stage 5 passes the checker the unresolved cells that are safe on the sampled graph (a
    cell unsafe there stays P1-unsafe with any re-bloated U), all of them with
    ``checker_all_cells``, and the mask is the sampled graph's P1."""
    import shutil

    from reach.certify import workflow as certify_mod
    from reach.passes import verify as verify_pass

    run = str(tmp_path / "run")
    shutil.copytree(certified_run[0], run)
    safe = certify_mod._sampled_safe_mask(run, GRID[0] * GRID[1])
    assert safe.sum() == summarize(run)["p1"]["safe_cells"]
    planted = [3, 10, 20]
    with RunStore.open(run) as st:
        for k in planted:
            st.update_cell(k, verified_status="verified_unresolved", verified_method="cell-bounds")
    unresolved = sorted(k for k, m in _models(run).items()
                        if m.get("verified_method") == "cell-bounds"
                        and m["verified_status"] in ("verified_unresolved", "undecided"))
    assert set(planted) <= set(unresolved)
    mask = np.zeros(GRID[0] * GRID[1], dtype=bool)
    mask[10] = True                               # cell 10 safe on the sampled graph, others not
    monkeypatch.setattr(certify_mod, "_sampled_safe_mask", lambda run_dir, n: mask)
    asked = []

    def fake_verify_run(run_dir, cells, *args, **kwargs):
        asked.append(list(cells))
        return verify_pass.VerifyReport(len(cells), 0, 0.0, {}, 0, 0)

    monkeypatch.setattr(verify_pass, "verify_run", fake_verify_run)
    req = CertifyRequest(run_dir=run, network_path="unused", grid_shape=GRID, progress=False)
    system = build_system("taxinet", GRID)
    lines: list[str] = []
    rep = certify_mod._checker_stage(req, system, OPTIONS, lines.append)
    checked_before = [k for k, m in _models(run).items() if m.get("verified_method") == "checker"]
    assert asked[-1] == sorted({10, *checked_before})
    assert rep.detail["left_out_sampled_unsafe"] == len(unresolved) - 1
    assert "left out" in lines[0]
    rep = certify_mod._checker_stage(req, system, replace(OPTIONS, checker_all_cells=True),
                                     lines.append)
    assert asked[-1] == sorted(set(unresolved) | set(checked_before))
    assert rep.detail["left_out_sampled_unsafe"] == 0


def test_checker_work_budget_reaches_the_checker():
    """--checker-max-boxes becomes the checker's box budget (the verdicts then do not depend on
    load); without it the checker keeps its own; a budget below 1 is refused."""
    from checker.errors import InputError
    from checker.options import VerifyOptions
    from reach.certify.workflow import _checker_options
    assert _checker_options(CertifyOptions(checker_max_boxes=7))[0].bab_max_boxes == 7
    assert _checker_options(CertifyOptions())[0].bab_max_boxes == VerifyOptions().bab_max_boxes
    with pytest.raises(InputError):
        CertifyOptions(checker_max_boxes=0)
