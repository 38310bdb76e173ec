"""`checker verify cell_K --bench DIR | --run RUN` against real vnngen output and a real store.

The benchmark folder is written by ``vnngen export`` (io form) from the same cell models that
the run's store holds, so both ways must build the same query and reach the same verdict.
"""
from __future__ import annotations

import json

import pytest

from checker.cli import main
from reach.store.run_store import RunStore
from tests.vnngen.conftest import make_mlp, synthetic_models
from vnngen.cli import main as vnngen_main

CELLS = [1290, 8001]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture
def setup(tmp_path, capsys):
    net = make_mlp(tmp_path / "ctrl.onnx")
    models = synthetic_models(CELLS, seed=4)
    (tmp_path / "models.json").write_text(json.dumps(models))
    run = tmp_path / "run"
    with RunStore.open(str(run), create=True) as st:
        st.set_meta({"system": "taxinet", "grid": [128, 128], "options_hash": "h",
                     "network": {"path": str(net), "sha256": ""}})
        for m in models:
            st.put_cell(int(m["id"].split("_")[1]), m, "h")
    bench = tmp_path / "bench"
    rc = vnngen_main(["export", "--models", str(tmp_path / "models.json"), "--network", str(net),
                      "--out", str(bench), "--form", "io", "--no-progress"])
    capsys.readouterr()
    assert rc == 0
    return bench, run


@pytest.mark.parametrize("cell", [f"cell_{k}" for k in CELLS])
def test_bench_and_run_give_the_same_verdict(setup, capsys, cell):
    bench, run = setup
    got = []
    for flag, where in (("--bench", bench), ("--run", run)):
        rc = main(["verify", cell, flag, str(where), "--json", "--timeout", "60"])
        out, err = capsys.readouterr()
        assert rc == 0, err
        got.append(json.loads(out)["result"])
    assert got[0] == got[1] and got[0] in ("sat", "unsat"), got


def test_index_form_of_the_cell_id_in_a_benchmark(setup, capsys):
    bench, _ = setup
    i, j = divmod(CELLS[0], 128)
    assert main(["verify", f"cell_{i}_{j}", "--bench", str(bench)]) == 0
    a = capsys.readouterr().out
    assert main(["verify", f"cell_{CELLS[0]}", "--bench", str(bench)]) == 0
    assert capsys.readouterr().out == a


def test_cell_missing_from_the_run(setup, capsys):
    _, run = setup
    rc = main(["verify", "cell_5", "--run", str(run)])
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err
