"""Models from a reach run (through RunStore) and the in-memory API ``query_for_cell``."""
from __future__ import annotations

import importlib
import pkgutil
from pathlib import Path

import numpy as np
import pytest

import vnngen
from checker.io.vnnlib import parse_vnnlib
from reach.store.run_store import RunStore
from tests.vnngen.conftest import synthetic_models
from vnngen.cli import main
from checker.errors import InputError
from vnngen.network import Form
from vnngen.query import query_for_cell


@pytest.fixture
def run_dir(tmp_path, tiny_net):
    """A reach store with 4 cell models (one unresolved) made on the tiny network."""
    run = tmp_path / "run"
    models = synthetic_models([5, 6, 7, 1290])
    models[2].update(slope=None, intercept=None, U=None, gamma=None, status="unresolved")
    with RunStore.open(str(run), create=True) as st:
        st.set_meta({"system": "taxinet", "grid": [128, 128], "network": str(tiny_net),
                     "network_sha256": "x"})
        for m in models:
            st.put_cell(int(m["id"].split("_")[1]), m, "h")
    return run


def test_export_from_run(run_dir, tmp_path, capsys):
    assert main(["export", "--run", str(run_dir), "--out", str(tmp_path / "b"),
                 "--no-progress"]) == 0
    out = capsys.readouterr()
    assert "3 instances" in out.out and "1 cell(s) without a model" in out.err
    assert main(["export", "--run", str(run_dir), "--cells", "cell_7", "--out",
                 str(tmp_path / "c")]) == 2
    assert "no model for cell_7" in capsys.readouterr().err


@pytest.mark.parametrize("form", list(Form))
def test_query_for_cell(run_dir, tiny_net, form):
    b = query_for_cell("cell_0_5", run=str(run_dir), form=form)
    assert b.cell == "cell_5" and b.network_path == str(tiny_net)
    assert b.spec.n_x == 4 and b.spec.n_y == {Form.SKIP: 5, Form.PERCELL: 2, Form.IO: 1,
                                              Form.PORTABLE: 2}[form]
    parsed = parse_vnnlib(b.vnnlib)
    np.testing.assert_array_equal(parsed.queries[0].input_box, b.spec.queries[0].input_box)
    if form is Form.IO:
        assert b.network.graph.output[0].name == "output"


def test_query_errors(run_dir, tmp_path):
    with pytest.raises(InputError, match="outside the grid"):
        query_for_cell("cell_99999", run=str(run_dir))
    with pytest.raises(InputError, match="exactly one source"):
        query_for_cell("cell_5")
    with pytest.raises(InputError, match="no reach store"):
        query_for_cell("cell_5", run=str(tmp_path))


def test_changed_network_refused(run_dir, tiny_net):
    import hashlib
    with RunStore.open(str(run_dir)) as st:
        st.set_meta({"network_sha256": hashlib.sha256(b"other").hexdigest()})
    with pytest.raises(InputError, match="changed since the run"):
        query_for_cell("cell_5", run=str(run_dir))
    assert query_for_cell("cell_5", run=str(run_dir), network=str(tiny_net)).cell == "cell_5"


def test_public_api_and_docstrings():
    for name in vnngen.__all__:
        assert hasattr(vnngen, name), name
    for mod in pkgutil.iter_modules(vnngen.__path__):
        m = importlib.import_module(f"vnngen.{mod.name}")
        assert m.__doc__ and len(m.__doc__.strip()) > 40, mod.name
        assert len(Path(m.__file__).read_text().splitlines()) <= 400, mod.name
        for name in getattr(m, "__all__", []):
            assert hasattr(m, name), (mod.name, name)
