"""Sampled-data guarantees: certified for every sampling gap <= H (any jitter) and delay <= D.

The certified run is the small ReLU controller of ``test_verify_pass`` on an 8 x 8 TaxiNet grid
(large cells, so the held control differs visibly from the continuous one). The soundness tests
simulate the *ONNX* network loop (onnxruntime) with the output held between samples and applied
after a delay: random aperiodic gaps uniform in (0, H], adversarial gaps (the largest gap where
the network's output moves fastest, the latent corner pushing hardest), fresh random latents at
every sample, over several graph steps from cells safe at H. At every integration point the
applied control minus the cell's a·s + b lies in the stored U_H, the state stays in the cell's
region, each graph step ends in a certified successor that is itself certified at H.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest

from reach.base.cells import cell_number
from reach.base.reach_options import ReachOptions
from reach.certify.workflow import CertifyOptions, CertifyRequest, certify, parse_periods
from reach.cli.main import main
from reach.engine.proofs import sampled_data as sd
from reach.engine.proofs.sampled_data import SampledDataOptions, speed_bounds
from reach.graph.cell_graph import CellGraph, safe_region
from reach.graph.time_property import time_boxes_of
from reach.passes.sampled_data import SAMPLED_FIELD, proven_cell, sampled_data_run
from reach.results.summary import run_summary
from reach.store.run_store import RunStore
from reach.systems.registry import build_system
from tests.reach.test_certify import FAST, GRID
from tests.reach.test_verify_pass import _controller

PERIODS = (0.05, 0.1, 0.2)
OPTIONS = CertifyOptions(checker=False, tighten_max_cells=0, sharpen_max_cells=0,
                         loose_max_cells=0, refine_max_boxes=200, max_periods_s=PERIODS)


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> tuple[str, str]:
    d = tmp_path_factory.mktemp("sampled")
    net = _controller(d / "tiny.onnx")
    req = CertifyRequest(run_dir=str(d / "run"), network_path=str(net), grid_shape=GRID,
                         progress=False)
    certify(req, FAST, ReachOptions(), OPTIONS)
    return req.run_dir, str(net)


def _models(run_dir: str) -> dict[int, dict]:
    with RunStore.open(run_dir, read_only=True) as st:
        return {cell_number(m["id"]): m for m in st.cells(st.meta()["options_hash"])}


def _graph(models: dict[int, dict], tag: str, n: int) -> CellGraph:
    succ, safe = {}, set()
    for k, m in models.items():
        rec = (m.get(SAMPLED_FIELD) or {}).get(tag)
        if rec and rec["status"] == "certified" and not rec["leaves_grid"]:
            succ[k] = [cell_number(s) for s in rec["successors"]]
            safe.add(k)
    return CellGraph(n, succ, frozenset(set(range(n)) - safe))


def test_zero_period_is_the_infinite_frequency_answer(run):
    """H = D = 0 is the ∞ Hz certified graph itself; it is never computed again or stored."""
    run_dir, _ = run
    s = run_summary(run_dir)
    rows = s["sampled_data"]
    assert rows[0]["max_period_s"] == 0 and rows[0]["p1"] == {
        "safe_cells": s["certified"]["p1"]["safe_cells"],
        "safe_percent": s["certified"]["p1"]["safe_percent"]}
    assert rows[0]["p2"]["cells_per_step"] == s["certified"]["p2"]["cells_per_step"]
    assert [r["max_period_s"] for r in rows] == [0.0, *PERIODS]
    with pytest.raises(Exception, match="∞ Hz analysis itself"):
        sampled_data_run(run_dir, SampledDataOptions(0.0, 0.0))
    # the engine at lag 0 adds nothing: U_0 = U, past region = the cell
    assert sd.hold_interval(np.array([1.0, -2.0]), np.array([[-3.0, 4.0], [1.0, 2.0]]),
                            0.0) == (0.0, 0.0)


def test_p1_does_not_grow_with_the_period(run):
    """Certified P1 is non-increasing in H, and each H-certified cell was certified at ∞ Hz."""
    run_dir, _ = run
    rows = run_summary(run_dir)["sampled_data"]
    p1 = [r["p1"]["safe_cells"] for r in rows]
    assert p1 == sorted(p1, reverse=True), p1
    certified = [r["certified_cells"] for r in rows]
    assert certified == sorted(certified, reverse=True), certified
    assert certified[1] > 0, "the test needs cells certified at the smallest period"
    models = _models(run_dir)
    for m in models.values():
        for rec in (m.get(SAMPLED_FIELD) or {}).values():
            if rec["status"] == "certified":
                assert m["verified_status"] == "verified"


def test_rerun_computes_nothing(run):
    run_dir, _ = run
    rep = sampled_data_run(run_dir, SampledDataOptions(PERIODS[0], 0.0))
    assert rep.computed == 0 and rep.skipped > 0


def test_speed_bounds_contain_dense_samples():
    """The Taylor speed bound holds at 10^5 points of a box × a control range."""
    system = build_system("taxinet", GRID)
    rng = np.random.default_rng(0)
    for box, phi in (([[-1.0, 2.0], [-5.0, 8.0]], (-20.0, 15.0)),
                     ([[3.0, 3.5], [10.0, 12.0]], (-2.0, -1.0))):
        box = np.array(box)
        v = speed_bounds(system.plant, box, phi)
        x = box[:, 0] + rng.random((100000, 2)) * (box[:, 1] - box[:, 0])
        f = system.plant.f(x, phi[0] + rng.random(100000) * (phi[1] - phi[0]))
        assert np.all(f >= v[:, 0]) and np.all(f <= v[:, 1])


class _Onnx:
    """The ONNX network in onnxruntime, one row at a time (its input has batch size 1)."""

    def __init__(self, path: str, system) -> None:
        self.sess = ort.InferenceSession(path, providers=["CPUExecutionProvider"])
        self.name = self.sess.get_inputs()[0].name
        self.c = system.contract

    def __call__(self, s: np.ndarray, z: np.ndarray) -> np.ndarray:
        x = self.c.network_input(s, z).astype(np.float32)
        return np.array([self.sess.run(None, {self.name: row[None]})[0][0, 0] for row in x],
                        dtype=float)


def _simulate(system, net, models, tag, lag_h, delay, x0, rng, mode, steps=3, dt=2e-3):
    """Sampled loop from x0 (n, 2) over ``steps`` graph steps; asserts the module's checks.

    ``mode``: "random" (gaps uniform in (0, H], random latents) or "adversarial" (gap H where
    the output moves fastest, else H/8; the latent corner pushing φ away from a·s + b)."""
    c = system.contract
    n = len(x0)
    corners = np.array([[a, b] for a in (c.latent_low[0], c.latent_high[0])
                        for b in (c.latent_low[1], c.latent_high[1])]) if c.n_latent else None
    sign = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)

    def sample(s):
        if corners is None:                      # no latents: the network at the state
            return net(s, np.zeros((len(s), 0)))
        if mode == "random":
            z = c.latent_low + rng.random((n, 2)) * (np.array(c.latent_high) -
                                                    np.array(c.latent_low))
            return net(s, z)
        vals = np.stack([net(s, np.repeat(z[None], n, 0)) for z in corners], axis=1)
        return np.where(sign > 0, vals.max(axis=1), vals.min(axis=1))

    rates: list[float] = []

    def next_gap(s, held):
        if mode == "random":
            return lag_h * (1.0 - rng.random())                 # uniform in (0, H]
        ahead = s + 0.01 * system.plant.f(s, held)
        rate = float(np.max(np.abs(sample(ahead) - held)) / 0.01)
        rates.append(rate)
        return lag_h if rate >= np.median(rates) else lag_h / 8

    x = np.array(x0, dtype=float)
    cells = [_cell_of(system, p) for p in x]
    # at time 0 the value applied was sampled at s(0) (a state of the past region: the cell)
    pending = [(delay, sample(x))]            # (time applied, value)
    applied = sample(x)
    t, next_sample = 0.0, 0.0 + (lag_h * (1.0 - rng.random()) if mode == "random" else 0.0)
    for step in range(steps):
        # a run goes on while its cell is certified at H (the guarantee ends at one that is not)
        keep = np.array([_certified_at(models[k], tag) for k in cells])
        if step == 0:
            assert keep.all()
        if not keep.any():
            break
        x, applied, sign = x[keep], applied[keep], sign[keep]
        pending = [(a, v[keep]) for a, v in pending]
        cells = [k for k, ok in zip(cells, keep) if ok]
        n = len(x)
        recs = [models[k][SAMPLED_FIELD][tag] for k in cells]
        gam = np.array([r.get("gamma") or models[k].get("verified_gamma") or models[k]["gamma"]
                        for r, k in zip(recs, cells)])         # the region of the H proof
        lin = [proven_cell(models[k]) for k in cells]
        u_h = np.array([r["U"] for r in recs])
        t0_step, t_end = step * system.step_s, (step + 1) * system.step_s
        while t < t_end - 1e-12:
            events = [t_end, next_sample] + [p[0] for p in pending]
            h = min(dt, min(e for e in events if e > t + 1e-12) - t)
            phi = applied
            x = _rk4(system.plant.f, x, phi, h)
            t += h
            resid = phi - np.array([cl.slope @ p + cl.intercept for cl, p in zip(lin, x)])
            assert np.all(resid >= u_h[:, 0] - 1e-9) and np.all(resid <= u_h[:, 1] + 1e-9), \
                (tag, mode, t, resid, u_h)
            assert np.all((x >= gam[:, :, 0] - 1e-9) & (x <= gam[:, :, 1] + 1e-9)), (tag, t)
            if system.time_property is not None:          # the sets the window check reads
                for r, p in zip(recs, x):
                    assert _in_time_boxes(r["time_boxes"], t - t0_step, p), (tag, mode, t, p)
            for p in [p for p in pending if p[0] <= t + 1e-12]:
                applied = p[1]
                pending.remove(p)
            if t >= next_sample - 1e-12:
                value = sample(x)
                arrive = t + (delay * rng.random() if mode == "random" else delay)
                # outputs are applied in order: never before an earlier sample's
                pending.append((max([arrive] + [p[0] for p in pending]), value))
                if delay == 0:
                    applied = value
                    pending.pop()
                next_sample = t + next_gap(x, applied)
        new = [_cell_of(system, p) for p in x]
        for k, k2 in zip(cells, new):
            assert k2 in [cell_number(s) for s in models[k][SAMPLED_FIELD][tag]["successors"]]
        cells = new
    return x


def _in_time_boxes(stored: dict, tau: float, p: np.ndarray) -> bool:
    """The point lies in a stored time box whose sub-interval holds the step time ``tau``."""
    return any(float(a) - 1e-12 <= tau <= float(b) + 1e-12 and
               np.all(p >= box[:, 0] - 1e-9) and np.all(p <= box[:, 1] + 1e-9)
               for a, b, box in time_boxes_of(stored))


def _certified_at(m: dict, tag: str) -> bool:
    rec = (m.get(SAMPLED_FIELD) or {}).get(tag)
    return bool(rec) and rec["status"] == "certified" and not rec["leaves_grid"]


def _cell_of(system, p) -> int:
    g = system.grid
    idx = [min(int((p[i] - g.low[i]) / ((g.high[i] - g.low[i]) / g.shape[i])), g.shape[i] - 1)
           for i in range(len(g.shape))]
    k = 0
    for i, d in zip(idx, g.shape):
        k = k * d + i
    return k


def _rk4(f, x, phi, h):
    k1 = f(x, phi)
    k2 = f(x + 0.5 * h * k1, phi)
    k3 = f(x + 0.5 * h * k2, phi)
    k4 = f(x + h * k3, phi)
    return x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def _safe_starts(system, models, tag, rng, n_cells=3, per_cell=8):
    """Cells certified at H (P1-safe ones first, when there are any)."""
    g = _graph(models, tag, system.grid.n_cells)
    safe = [k for k in np.nonzero(safe_region(g).safe_mask)[0]] or \
        [k for k, m in models.items() if _certified_at(m, tag)]
    chosen = rng.choice(safe, size=min(n_cells, len(safe)), replace=False)
    return [(int(k), system.grid.box(int(k))) for k in chosen], per_cell


@pytest.mark.parametrize("mode", ["random", "adversarial"])
@pytest.mark.parametrize("period", [PERIODS[0], PERIODS[1]])
def test_sampled_network_loop_stays_in_the_certified_sets(run, mode, period):
    run_dir, net_path = run
    system = build_system("taxinet", GRID)
    models = _models(run_dir)
    tag = SampledDataOptions(period, 0.0).tag
    rng = np.random.default_rng(int(period * 1000) + len(mode))
    starts, per = _safe_starts(system, models, tag, rng)
    assert starts, "the test needs cells safe at this period"
    net = _Onnx(net_path, system)
    for k, box in starts:
        x0 = box[:, 0] + rng.random((per, 2)) * (box[:, 1] - box[:, 0])
        _simulate(system, net, models, tag, period, 0.0, x0, rng, mode)


def test_delay_is_covered(run):
    """A delay D: the loop with samples applied up to D late stays in the sets of (H, D)."""
    run_dir, net_path = run
    q = SampledDataOptions(0.05, 0.05)
    sampled_data_run(run_dir, q)
    system = build_system("taxinet", GRID)
    models = _models(run_dir)
    rng = np.random.default_rng(7)
    starts, per = _safe_starts(system, models, q.tag, rng, n_cells=2)
    net = _Onnx(net_path, system)
    for k, box in starts:
        x0 = box[:, 0] + rng.random((per, 2)) * (box[:, 1] - box[:, 0])
        _simulate(system, net, models, q.tag, 0.05, 0.05, x0, rng, "adversarial", steps=2)


def test_cli_sweep_and_summary_json(run, capsys):
    """``reach certify RUN --max-period ...`` adds the rows; ``reach summary --json`` has them."""
    run_dir, net = run
    assert parse_periods("0.1, 0.02,0.1") == (0.02, 0.1)
    assert main(["summary", run_dir, "--json"]) == 0
    out = capsys.readouterr().out
    assert '"sampled_data"' in out and '"max_period_s": 0.2' in out
    assert main(["summary", run_dir]) == 0
    assert "H <= 0.05 s, D <= 0 s: P1" in capsys.readouterr().out
    assert main(["certify", run_dir, "--max-period", "1.5", "--no-progress"]) == 2
    assert "one graph step" in capsys.readouterr().err


# -- the single pendulum: a time-window property answered per H --------------------------------
SP_ONNX = Path(__file__).resolve().parents[3] / "shared" / "archcomp" / "single_pendulum.onnx"
SP_GRID = (11, 9)
SP_PERIODS = (0.02, 0.05)


@pytest.fixture(scope="module")
def sp_run(tmp_path_factory: pytest.TempPathFactory) -> str:
    """`reach certify --system single_pendulum --cells reachable --max-period 0.02,0.05` on a
    coarse grid, fewer simulations per cell (speed only)."""
    if not SP_ONNX.exists():
        pytest.skip("../shared/archcomp not present")
    from reach.base.options import GammaGrowth, PipelineOptions
    from reach.systems import single_pendulum

    po = PipelineOptions(gamma_growth=GammaGrowth.ESCAPE, n_sims=24, n_regression=400,
                         **single_pendulum().pipeline_defaults())
    req = CertifyRequest(run_dir=str(tmp_path_factory.mktemp("sp_sampled") / "cert"),
                         network_path=str(SP_ONNX), system="single_pendulum",
                         grid_shape=SP_GRID, progress=False, cells="reachable")
    certify(req, po, ReachOptions(), CertifyOptions(max_periods_s=SP_PERIODS), echo=lambda s: 0)
    return req.run_dir


class _Plain:
    """A network without latents in onnxruntime: the state is its input."""

    def __init__(self, path: Path) -> None:
        self.sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        self.name = self.sess.get_inputs()[0].name

    def __call__(self, s: np.ndarray, z: np.ndarray) -> np.ndarray:
        y = self.sess.run(None, {self.name: np.asarray(s, dtype=np.float32)})[0]
        return np.asarray(y, dtype=float).reshape(len(s), -1)[:, 0]


def _held_theta_max(net, start, period_s: float, t0: float, t1: float, dt: float) -> float:
    """Largest θ on [t0, t1] of the loop sampled every ``period_s`` from ``start`` (RK4)."""
    system = build_system("single_pendulum", SP_GRID)
    x = np.array([start], dtype=float)
    t, worst, u = 0.0, -np.inf, None
    n_per = int(round(period_s / dt))
    for j in range(int(round(t1 / dt))):
        if j % n_per == 0:
            u = net(x, None)
        x = _rk4(system.plant.f, x, u, dt)
        t = (j + 1) * dt
        if t >= t0 - 1e-12:
            worst = max(worst, float(x[0, 0]))
    return worst


@pytest.mark.shared
def test_pendulum_property_per_period_is_violated_by_a_replayed_sampling(sp_run):
    """Every period H > 0 admits fast sampling, which follows the continuous loop that breaks
    the property: each row is violated, its counterexample samples at most every H and breaks
    θ <= 1 in an independent onnxruntime replay; the ∞ Hz row carries the run's own answer."""
    s = run_summary(sp_run)
    rows = s["sampled_data"]
    assert rows[0]["property"]["answer"] == s["property"]["answer"] == "violated"
    net = _Plain(SP_ONNX)
    for r in rows[1:]:
        p = r["property"]
        assert p["answer"] == "violated", p["reason"]
        cex = p["counterexample"]
        assert 0 < cex["period_s"] <= r["max_period_s"] + 1e-12
        assert _held_theta_max(net, cex["start"], cex["period_s"], 0.5, 1.0,
                               cex["period_s"] / 10) > 1.0
        assert p["proof"]["holds"] is False


@pytest.mark.shared
def test_pendulum_certified_cells_keep_their_sets_with_the_hold(sp_run):
    """Each cell certified at H keeps time boxes (what the window check reads) that contain its
    sets' start box and lie inside its region γ."""
    models = _models(sp_run)
    n = 0
    for m in models.values():
        for tag, rec in (m.get(SAMPLED_FIELD) or {}).items():
            if rec["status"] != "certified":
                continue
            n += 1
            boxes = time_boxes_of(rec["time_boxes"])
            assert boxes[0][0] == 0 and abs(float(boxes[-1][1]) - 0.1) < 1e-12
            gam = np.array(rec["gamma"])
            box = np.array(m["box"])
            assert np.all(boxes[0][2][:, 0] <= box[:, 0]) and np.all(boxes[0][2][:, 1] >= box[:, 1])
            for _, _, b in boxes:
                assert np.all(b[:, 0] >= gam[:, 0] - 1e-12) and np.all(b[:, 1] <= gam[:, 1] + 1e-12)
    assert n > 0


@pytest.mark.shared
@pytest.mark.parametrize("mode", ["random", "adversarial"])
@pytest.mark.parametrize("period", SP_PERIODS)
def test_pendulum_sampled_network_loop_stays_in_the_stored_sets(sp_run, mode, period):
    """The ONNX pendulum loop, output held between samples (random gaps in (0, H], or the
    largest gaps where the output moves fastest), from the initial set's certified cells:
    U_λ, γ, the stored time boxes and the successors hold at every integration point."""
    system = build_system("single_pendulum", SP_GRID)
    models = _models(sp_run)
    tag = SampledDataOptions(period, 0.0).tag
    rng = np.random.default_rng(int(period * 1000) + len(mode))
    init = np.array(system.time_property.initial_box, dtype=float)
    start_cells = [k for k in system.grid.cells_touching(init)[0] if _certified_at(models[k], tag)]
    assert start_cells, "the test needs initial cells certified at this period"
    net = _Plain(SP_ONNX)
    for k in start_cells:
        box = system.grid.box(k)
        lo, hi = np.maximum(box[:, 0], init[:, 0]), np.minimum(box[:, 1], init[:, 1])
        x0 = lo + rng.random((6, 2)) * (hi - lo)
        x0 = np.array([p for p in x0 if _cell_of(system, p) == k])
        if len(x0):
            _simulate(system, net, models, tag, period, 0.0, x0, rng, mode, steps=4)


@pytest.mark.shared
def test_pendulum_reachable_bounds_cover_the_regions(sp_run):
    """`--cells reachable`: the bounds run holds every cell a stored region γ meets, so no
    cell is left undecided for lack of bounds (each such cell would cost a checker call)."""
    system = build_system("single_pendulum", SP_GRID)
    models = _models(sp_run)
    with RunStore.open(str(Path(sp_run) / "bounds-20hz"), read_only=True) as st:
        held = {cell_number(m["id"]) for m in st.cells(st.meta()["options_hash"])}
    for m in models.values():
        met = set(system.grid.cells_touching(np.asarray(m["gamma"], dtype=float))[0])
        assert met <= held, sorted(met - held)[:5]
        assert m.get("verified_status") != "undecided"
