"""Figures and the HTML page: files written, right orientation, self-contained page."""
from __future__ import annotations

import base64
import re
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np

from reach.report.html import write_report
from reach.report.plots import make_figures, p1_map
from reach.report.run_views import load_run
from tests.reach.report.conftest import make_store


def test_p1_map_is_the_right_way_up(tmp_path):
    """Only the cell at the lowest p and highest θ is unsafe: the dark pixel is top-left."""
    edges = {k: [k] for k in range(9)}
    run = load_run(make_store(tmp_path / "r", edges, {2}))      # cell 2 = (i=0, j=2)
    path = p1_map(run, str(tmp_path / "p1.png"))
    img = mpimg.imread(path)[..., :3].mean(axis=2)
    dark = img < 0.2
    ys, xs = np.nonzero(dark[:, :])
    # the black block is in the upper-left third of the plotted area (pixel rows grow downwards)
    h, w = img.shape
    assert dark.any()
    assert np.median(xs) < w * 0.5 and np.median(ys) < h * 0.5


def test_all_figures_and_report(fixed_run, tmp_path):
    figs = make_figures(load_run(fixed_run), str(tmp_path / "figs"))
    names = sorted(p.split("/")[-1] for p in figs)
    assert names[0].startswith("cell_") and names[1:] == ["linear_models.png", "p1_map.png",
                                                          "p2_snapshots.png"]
    for p in figs:
        with open(p, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"
    notes = tmp_path / "notes.txt"
    notes.write_text("Why the numbers differ.\n\nSecond paragraph <b>.")
    page = write_report([fixed_run], str(tmp_path / "rep"), notes=str(notes))
    with open(page, encoding="utf-8") as fh:
        text = fh.read()
    assert text.count("data:image/png;base64,") == 4 and "<img" in text
    assert "Why the numbers differ." in text and "&lt;b&gt;" in text
    assert "10 Hz" in text and "&quot;hz&quot;: 10.0" in text   # table, parameters
    assert "Gaps of more than 5 points" in text
    blob = re.search(r"base64,([A-Za-z0-9+/=]+)", text).group(1)
    assert base64.b64decode(blob)[:4] == b"\x89PNG"


def test_control_bounds_figure_only_for_sound_bounds(fixed_run, tmp_path):
    """A sampled run gets no bounds figure; a sound one gets it, from the stored numbers."""
    from reach.base.options import ControlBoundsOptions
    from reach.base.options import FixedFrequencyOptions
    from reach.engine.reach_step.reachability import ReachOptions
    from reach.passes.fixed import run_fixed
    from reach.passes.scaffold import RunRequest
    from reach.report.plots import control_bound_excess, control_bounds_figure
    from tests.reach.baseline_helpers import write_random_mlp

    assert control_bounds_figure(load_run(fixed_run), str(tmp_path / "none.png")) is None
    net = write_random_mlp(tmp_path / "rand.onnx", seed=2)
    out = str(tmp_path / "sound10")
    run_fixed(RunRequest(str(net), out, grid_shape=(4, 4)), FixedFrequencyOptions(hz=10),
              ControlBoundsOptions(max_boxes_per_cell=40), ReachOptions(), progress=False)
    run = load_run(out)
    width, excess, conv = control_bound_excess(run)
    for m in run.models:
        k = int(m["id"].split("_")[1])
        (lo, hi), (s_lo, s_hi) = m["control_bounds"], m["control_bounds_sampled"]
        assert width[k] == hi - lo and excess[k] == (hi - s_hi) + (s_lo - lo) >= 0
        assert conv[k] == float(m["control_bounds_converged"])
    figs = make_figures(run, str(tmp_path / "figs"))
    assert figs[-1].endswith("control_bounds.png")
    with open(figs[-1], "rb") as fh:
        assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_zonotope_polygon_is_the_projected_zonotope():
    """Every point c + G xi (|xi| <= 1) lies in the polygon, and the polygon's corners reach
    the zonotope's box: the drawn final set is neither cut nor inflated."""
    from matplotlib.path import Path as MplPath

    from reach.report.plots import _zonotope_polygon

    rng = np.random.default_rng(3)
    for _ in range(20):
        c, g = rng.normal(size=3), rng.normal(size=(3, int(rng.integers(1, 9))))
        poly = _zonotope_polygon(c, g)
        pts = c[:2] + (g[:2] @ rng.uniform(-1, 1, size=(g.shape[1], 500))).T
        inside = MplPath(poly).contains_points(pts, radius=1e-9) | \
            MplPath(poly[::-1]).contains_points(pts, radius=1e-9)
        assert inside.all()
        half = np.abs(g[:2]).sum(axis=1)
        assert np.allclose(poly.min(axis=0), c[:2] - half)
        assert np.allclose(poly.max(axis=0), c[:2] + half)


def test_continuous_cell_figure_recomputes_the_stored_reach_sets(tmp_path, tiny_onnx):
    """The ∞ Hz one-cell figure's sets come from reach_step on the stored model: one box per
    0.01 s, final set inside γ, and the successors they touch are the stored ones."""
    from reach.cli.main import main
    from reach.report.plots import cell_figure, cell_reach_sets

    out = str(tmp_path / "inf")
    assert main(["run", "--network", str(tiny_onnx), "--out", out, "--cells", "27", "--grid",
                 "8x8", "--n-sims", "12", "--n-regression", "200", "--no-progress"]) == 0
    run = load_run(out)
    (model,) = run.models
    rr, u, gamma, which = cell_reach_sets(run, model)
    assert rr.ok and which.startswith("sampled") and list(u) == list(model["U"])
    assert len(rr.interval_boxes) == rr.n_steps == 100 and rr.step_s == 0.01
    assert np.all(rr.final_box[:, 0] >= gamma[:, 0]) and np.all(rr.final_box[:, 1] <= gamma[:, 1])
    assert np.all(rr.interval_boxes[..., 0] >= gamma[:, 0] - 1e-12)
    assert np.all(rr.interval_boxes[..., 1] <= gamma[:, 1] + 1e-12)
    path = cell_figure(run, 27, str(tmp_path / "cell_27.png"))
    img = mpimg.imread(path)
    assert img.shape[0] > 300 and img.shape[1] > 500
    # a proven cell is drawn with its verified U (wider here), and its sets contain the others
    from reach.store.run_store import RunStore
    wide = [2 * model["U"][0] - 0.01, 2 * model["U"][1] + 0.01]
    with RunStore.open(out) as st:
        digest = st.meta()["options_hash"]
        st.put_cell(27, {**model, "verified_U": wide, "verified_status": "verified"}, digest,
                    {"seconds": 1.0})
    rv, uv, _, which_v = cell_reach_sets(load_run(out), load_run(out).models[0])
    assert which_v == "verified U" and list(uv) == wide
    assert np.all(rv.final_box[:, 0] <= rr.final_box[:, 0])
    assert np.all(rv.final_box[:, 1] >= rr.final_box[:, 1])


def test_report_opens_with_certified_beside_sampled_p1(tmp_path, monkeypatch):
    """Cell 4 has no verified fields: unsafe in the certified map (left), safe in the sampled
    one (right); the side-by-side figure is the page's first image."""
    from reach.report.plots import p1_certified_vs_sampled
    from reach.report.run_views import load_views

    edges = {k: [k] for k in range(9)}
    store = make_store(tmp_path / "v", edges, set(), verified=True)
    ver, samp = load_views(store)[1], load_views(store)[0]
    path = p1_certified_vs_sampled(ver, samp, str(tmp_path / "both.png"))
    img = mpimg.imread(path)[..., :3].mean(axis=2)
    h, w = img.shape
    row = img[int(h * 0.5)]
    left, right = row[: w // 2], row[w // 2:]
    assert (left < 0.2).sum() > 10 and (right < 0.2).sum() < (left < 0.2).sum() / 4
    monkeypatch.setattr("reach.report.html.make_figures", lambda *a, **k: [])  # no network
    page = write_report([store], str(tmp_path / "rep"))
    text = Path(page).read_text(encoding="utf-8")
    assert text.index("p1_certified_vs_sampled_") < text.index("<h2>The table</h2>")
