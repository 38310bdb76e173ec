"""Rebuild the ten full-latent instances of VNN-COMP 2024 ``linearizenn`` from paper_cells.json.

``vnngen export --form percell --domain cell`` must give networks equal to theirs
(``AllInOne_i_j.onnx``) at random inputs to 1e-5 and property constants (input box, c0, c1 of
``prop_i_j.vnnlib``) equal to 1e-6. Two documented differences are allowed on the constants, both
on the sound side of ours: theirs are float32 roundings (up to ½ ulp_32 ≈ 1.9e-6 at |c| ≈ 40),
and ours are tightened by the slope-rounding margin δ (see vnngen/properties.py). After removing
both, the agreement is checked at 1e-6.
"""
from __future__ import annotations

import re

import numpy as np
import pytest

from tests.conftest import LINEARIZENN, PAPER_ONNX, SHARED
from vnngen.cli import main
from vnngen.models import load_models
from vnngen.network import read_onnx, run_onnx
from reach.systems import taxinet

pytestmark = pytest.mark.shared
PAPER_CELLS = SHARED / "taxinet" / "paper_cells.json"
_NUM = r"(-?\d+(?:\.\d*)?(?:[eE][-+]?\d+)?)"


def _constants(text: str) -> tuple[np.ndarray, float, float]:
    """(input box (4, 2), c0, c1) of a 2024-style percell property, by a tiny regex."""
    box = np.zeros((4, 2))
    for op, i, v in re.findall(rf"\(assert \((<=|>=) X_(\d) {_NUM}\)\)", text):
        box[int(i), 0 if op == ">=" else 1] = float(v)
    c0 = float(re.search(rf"\(>= Y_0 {_NUM}\)", text).group(1))
    c1 = float(re.search(rf"\(>= Y_1 {_NUM}\)", text).group(1))
    return box, c0, c1


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    if not (PAPER_CELLS.exists() and LINEARIZENN.exists()):
        pytest.skip("../shared absent")
    out = tmp_path_factory.mktemp("r") / "bench"
    rc = main(["export", "--models", str(PAPER_CELLS), "--cells", "all", "--form", "percell",
               "--domain", "cell", "--network", str(PAPER_ONNX), "--out", str(out),
               "--no-progress"])
    assert rc == 0
    return out


def test_networks_equal_theirs(exported):
    rng = np.random.default_rng(0)
    grid = taxinet().grid
    for m in load_models(str(PAPER_CELLS), grid).select(None):
        i, j = m.index
        mine = read_onnx(str(exported / "onnx" / f"AllInOne_{m.id}.onnx"))
        theirs = read_onnx(str(LINEARIZENN / "onnx" / f"AllInOne_{i}_{j}.onnx"))
        x = np.concatenate([rng.uniform(-0.8, 0.8, (12, 2)), rng.uniform(-2, 2, (12, 2))], 1)
        np.testing.assert_allclose(run_onnx(mine, x), run_onnx(theirs, x), rtol=0, atol=1e-5)


def test_constants_equal_theirs(exported):
    grid = taxinet().grid
    for m in load_models(str(PAPER_CELLS), grid).select(None):
        i, j = m.index
        mbox, m0, m1 = _constants((exported / "vnnlib" / f"{m.id}.vnnlib").read_text())
        tbox, t0, t1 = _constants((LINEARIZENN / "vnnlib" / f"prop_{i}_{j}.vnnlib").read_text())
        np.testing.assert_allclose(mbox, tbox, rtol=0, atol=1e-6)
        # ours are never easier: the box contains theirs up to their float32 rounding
        assert np.all(mbox[:, 0] <= tbox[:, 0] + 1e-7) and np.all(mbox[:, 1] >= tbox[:, 1] - 1e-7)
        # theirs = float32(U_ub + b), float32(-(U_lb + b)): undo both documented differences
        b, (lo, hi) = m.intercept, m.residual_bounds
        assert np.float32(hi + b) == np.float32(t0) and np.float32(-(lo + b)) == np.float32(t1)
        header = (exported / "vnnlib" / f"{m.id}.vnnlib").read_text()
        delta = float(re.search(rf"margin {_NUM}", header).group(1))
        assert delta < 2e-6
        assert m0 <= t0 + 1e-6 and m1 <= t1 + 1e-6          # ours: never easier
        ulp32 = lambda v: float(np.spacing(np.float32(abs(v))))   # noqa: E731
        assert abs((m0 + delta) - t0) <= 1e-6 + ulp32(t0) / 2
        assert abs((m1 + delta) - t1) <= 1e-6 + ulp32(t1) / 2
        assert abs((m0 + delta) - (hi + b)) <= 1e-6 and abs((m1 + delta) + (lo + b)) <= 1e-6
