"""Figures and the HTML page: files written, right orientation, self-contained page."""
from __future__ import annotations

import base64
import re

import matplotlib.image as mpimg
import numpy as np

from reach.report.html import write_report
from reach.report.plots import make_figures, p1_map
from reach.report.table import load_run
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
    figs = make_figures(fixed_run, str(tmp_path / "figs"))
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
    from reach.algorithms.control_bounds import ControlBoundsOptions
    from reach.algorithms.fixed_frequency import FixedFrequencyOptions
    from reach.algorithms.reachability import ReachOptions
    from reach.fixed_pipeline import run_fixed
    from reach.pipeline import RunRequest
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
