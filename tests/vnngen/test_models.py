"""Cell models: the three sources, and every validation error naming file, place and fix."""
from __future__ import annotations

import json

import numpy as np
import pytest

from reach.systems import taxinet
from tests.conftest import SHARED
from tests.vnngen.conftest import synthetic_models
from checker.errors import InputError
from vnngen.layout import model_json
from vnngen.models import Domain, load_models

GRID = taxinet().grid
PAPER_CELLS = SHARED / "taxinet" / "paper_cells.json"


def _write(tmp_path, data):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(data))
    return str(p)


def test_list_round_trip(models_file):
    ms = load_models(str(models_file), GRID)
    assert sorted(ms.models) == [0, 1, 5, 128, 129, 1290, 8000, 8001, 9000, 12000, 16382, 16383]
    m = ms.models[1290]
    assert m.index == (10, 10) and m.id == "cell_1290"
    np.testing.assert_array_equal(m.box, GRID.box(1290))
    assert np.all(m.state_box(Domain.GAMMA)[:, 0] < m.box[:, 0])
    again = [model_json(x) for x in ms.select(None)]
    src = json.loads(models_file.read_text())
    for a, b in zip(again, src):
        assert a["slope"] == b["slope"] and a["U"] == b["U"] and a["gamma"] == b["gamma"]


def test_single_object_accepted(tmp_path):
    ms = load_models(_write(tmp_path, synthetic_models([7])[0]), GRID)
    assert list(ms.models) == [7]


@pytest.mark.shared
def test_paper_cells_as_is():
    if not PAPER_CELLS.exists():
        pytest.skip("../shared absent")
    ms = load_models(str(PAPER_CELLS), GRID)
    assert len(ms.models) == 10
    m = ms.models[GRID.flat_of((10, 10))]
    np.testing.assert_allclose(m.box, [[-8.4375, -8.28125], [-25.3125, -24.84375]])
    np.testing.assert_allclose(m.gamma_box[0], [-8.504110524305206, -8.244106579282466])
    assert m.residual_bounds == (-0.8842870009189824, 0.744293579522875)


@pytest.mark.parametrize("field", ["slope", "U", "gamma", "box", "id", "intercept"])
def test_missing_field(tmp_path, field):
    entry = synthetic_models([3])[0]
    del entry[field]
    path = _write(tmp_path, [entry])
    want = rf"m\.json:\[0\]: cell model is missing field\(s\) {field}"
    with pytest.raises(InputError, match=want):
        load_models(path, GRID)


@pytest.mark.parametrize("mutate, message", [
    (lambda e: e.update(id="cell_16384"), "outside the grid"),
    (lambda e: e.update(id="cell_200_3"), "outside the grid"),
    (lambda e: e.update(index=[0, 4]), "does not match id"),
    (lambda e: e.update(box=[[0, 1], [0, 1]]), "is not the grid's box"),
    (lambda e: e.update(gamma=e["box"][:1] + [[0.0, 0.0]]), "does not contain the cell box"),
    (lambda e: e.update(U=[1.0, -1.0]), "U_lb > U_ub"),
    (lambda e: e.update(slope=[1.0]), "slope must be finite numbers of shape"),
    (lambda e: e.update(intercept="x"), "intercept must be a finite number"),
    (lambda e: e.update(slope=[float("nan"), 1.0]), "slope must be finite"),
    (lambda e: e.update(id=5), "id must be a string"),
])
def test_bad_entries(tmp_path, mutate, message):
    entry = synthetic_models([3])[0]
    mutate(entry)
    with pytest.raises(InputError, match=message) as err:
        load_models(_write(tmp_path, [entry]), GRID)
    assert "fix:" in err.value.one_line() and "m.json" in err.value.one_line()


def test_null_model_and_select(tmp_path):
    a, b = synthetic_models([3, 4])
    b.update(slope=None, U=None)
    ms = load_models(_write(tmp_path, [a, b]), GRID)
    assert list(ms.models) == [3] and ms.without_model == (4,)
    with pytest.raises(InputError, match="no model for cell_4"):
        ms.select([3, 4])


def test_duplicates_and_garbage(tmp_path):
    a = synthetic_models([3])[0]
    with pytest.raises(InputError, match="appears twice"):
        load_models(_write(tmp_path, [a, a]), GRID)
    with pytest.raises(InputError, match="models file not found"):
        load_models(str(tmp_path / "nope.json"), GRID)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(InputError, match="not a readable JSON"):
        load_models(str(tmp_path / "bad.json"), GRID)
    with pytest.raises(InputError, match="no cell models"):
        load_models(_write(tmp_path, []), GRID)


def test_paper_form_errors(tmp_path):
    item = {"slope_deg_per_m_and_deg_per_deg": [1, 2], "intercept_deg": 0.0, "U_deg": [-1, 1],
            "gamma_p_m": [-10, -9.5], "gamma_theta_deg": [-30, -29]}
    assert len(load_models(_write(tmp_path, {"0_0": item}), GRID).models) == 1
    with pytest.raises(InputError, match="outside the grid"):
        load_models(_write(tmp_path, {"128_0": item}), GRID)
    del item["U_deg"]
    with pytest.raises(InputError, match=r"0_0: paper cell is missing field\(s\) U_deg"):
        load_models(_write(tmp_path, {"0_0": item}), GRID)


def test_verified_u(tmp_path):
    a, b = synthetic_models([3, 4])
    a["verified_U"] = [-5.0, 5.0]
    path = _write(tmp_path, [a, b])
    plain = load_models(path, GRID)
    ver = load_models(path, GRID, use_verified=True)
    assert plain.models[3].residual_bounds == tuple(a["U"])
    assert ver.models[3].residual_bounds == (-5.0, 5.0)
    assert ver.models[4].residual_bounds == tuple(b["U"])      # no verified_U: U
    a["verified_U"] = [1.0, -1.0]
    with pytest.raises(InputError, match="U_lb > U_ub"):
        load_models(_write(tmp_path, [a]), GRID, use_verified=True)


@pytest.mark.shared
def test_paper_verified_u():
    if not PAPER_CELLS.exists():
        pytest.skip("../shared absent")
    raw = json.loads(PAPER_CELLS.read_text())
    key = next(k for k, v in raw.items() if "U_after_verification_deg" in v)
    cell = GRID.flat_of(tuple(int(v) for v in key.split("_")))
    ms = load_models(str(PAPER_CELLS), GRID, use_verified=True)
    assert ms.models[cell].residual_bounds == tuple(raw[key]["U_after_verification_deg"])
