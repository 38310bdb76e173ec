"""``python -m vnngen.submission``: calibrated, seeded, checked submission folders."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.vnngen.test_reader_conventions import _scoring_check, assert_folder
from tests.vnngen.conftest import synthetic_models
from vnngen.check import check_benchmark
from checker.errors import InputError
from vnngen.network import read_onnx, run_onnx
from vnngen.submission import main, sample_cells


def test_sample_cells_seeded():
    a = sample_cells(list(range(1000)), 10, 0)
    assert a == sample_cells(list(range(1000)), 10, 0)
    assert a != sample_cells(list(range(1000)), 10, 1)
    assert a == sorted(a) and len(set(a)) == 10
    assert sample_cells([3, 1], 10, 0) == [1, 3]
    with pytest.raises(InputError, match="--cells must be"):
        sample_cells([1], 0, 0)


def _fit(net, cell: int, u_scale: float) -> dict:
    """A least-squares model of the tiny net on one cell's gamma, U = u_scale x the range."""
    [entry] = synthetic_models([cell])
    gamma = np.array(entry["gamma"])
    rng = np.random.default_rng(cell)
    s = gamma[:, 0] + rng.random((300, 2)) * (gamma[:, 1] - gamma[:, 0])
    x = np.concatenate([rng.uniform(-0.8, 0.8, (300, 2)), s / [6.36615, 17.247995]], axis=1)
    y = run_onnx(read_onnx(str(net)), x)[:, 0]
    a, *_ = np.linalg.lstsq(np.c_[s, np.ones(300)], y, rcond=None)
    r = y - np.c_[s, np.ones(300)] @ a
    mid, half = (r.max() + r.min()) / 2, (r.max() - r.min()) / 2
    entry.update(slope=a[:2].tolist(), intercept=float(a[2] + mid),
                 U=[-u_scale * half, u_scale * half])
    return entry


@pytest.fixture
def two_cells(tmp_path, tiny_net):
    """cell_5000 with a U that sampling breaks over gamma (sat), cell_5001 with one that holds."""
    p = tmp_path / "two.json"
    p.write_text(json.dumps([_fit(tiny_net, 5000, 0.5), _fit(tiny_net, 5001, 3.0)]))
    return p


def test_submission_tiny(tmp_path, tiny_net, two_cells, capsys):
    out = tmp_path / "sub"
    argv = ["--out", str(out), "--models", str(two_cells), "--network", str(tiny_net),
            "--cells", "2", "--sat", "2", "--unsat", "2", "--timeout", "30", "--calibrate",
            "--name", "tiny"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "4 instances checked, 4 as expected, 4 solved" in printed
    cfg = json.loads((out / "benchmark.json").read_text())
    assert any(c["witness"] for c in cfg["cells"]) and any(c["proven_box"] for c in cfg["cells"])
    for v in ("1.0", "2.0"):
        rep = check_benchmark(str(out / v), require_portable=True)
        assert rep.ok and rep.n_instances == 4 and rep.timeout_sum_s == 120
    assert assert_folder(out / "1.0") == 4
    readme = (out / "README.md").read_text()
    assert "Expected verdicts: 2 sat, 2 unsat" in readme and readme.count("| yes |") == 4
    cexs = sorted((out / "1.0" / "counterexamples").iterdir())
    assert len(cexs) == 2
    rows = [r.split(",") for r in (out / "1.0" / "instances.csv").read_text().splitlines()]
    for cex in cexs:
        onnx_rel, prop_rel, _ = next(r for r in rows if cex.name.startswith(
            r[0].split("/")[1][:-5] + "_"))
        assert _scoring_check(out / "1.0" / onnx_rel, out / "1.0" / prop_rel, cex.read_text())
    # a rebuild from the calibration redraws the same files
    first = (out / "1.0" / "instances.csv").read_bytes()
    assert main(["--out", str(out), "--config", str(out / "benchmark.json"), "--no-table"]) == 0
    assert (out / "1.0" / "instances.csv").read_bytes() == first


def test_submission_bad_input(tmp_path, capsys):
    assert main(["--out", str(tmp_path / "s"), "--run", str(tmp_path / "none"),
                 "--calibrate"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "none" in err and "fix:" in err
    bad = tmp_path / "b.json"
    bad.write_text("{}")
    assert main(["--out", str(tmp_path / "s2"), "--config", str(bad)]) == 2


@pytest.mark.shared
def test_paper_folder_from_its_calibration(tmp_path, monkeypatch):
    """make benchmark-folder-paper's path: committed calibration + ../shared network."""
    from tests.conftest import PAPER_ONNX
    from tests.vnngen.test_reader_conventions import REPO
    cfg_file = REPO / "benchmarks" / "vnncomp_taxinet_paper" / "benchmark.json"
    if not PAPER_ONNX.exists():
        pytest.skip("../shared absent")
    monkeypatch.chdir(REPO)                        # the calibration names ../shared/... paths
    cfg = json.loads(cfg_file.read_text())
    cfg.update(n_sat=2, n_unsat=2)                  # a small draw keeps the test fast
    small = tmp_path / "cal.json"
    small.write_text(json.dumps(cfg))
    out = tmp_path / "paper"
    assert main(["--out", str(out), "--config", str(small), "--network", str(PAPER_ONNX),
                 "--name", "taxinet_paper", "--no-table"]) == 0
    assert (out / "network" / "AllInOne.onnx").read_bytes() == PAPER_ONNX.read_bytes()
    assert assert_folder(out / "1.0") == 4
    assert "Ali A. Bigdeli" in (out / "LICENSE").read_text()      # the network's own licence
    with pytest.raises(SystemExit):
        main(["--out", str(out), "--config", str(small), "--network", str(tmp_path / "x.onnx"),
              "--bogus"])


def test_check_reads_a_submission_folder_whole(tmp_path, tiny_net, two_cells):
    out = tmp_path / "sub"
    assert main(["--out", str(out), "--models", str(two_cells), "--network", str(tiny_net),
                 "--cells", "2", "--sat", "1", "--unsat", "1", "--calibrate", "--no-table",
                 "--name", "tiny"]) == 0
    rep = check_benchmark(str(out), require_portable=True)
    assert rep.ok and rep.n_instances == 4 and rep.n_networks == 4
    (out / "2.0" / "instances.csv").write_text("onnx/none.onnx,vnnlib/none.vnnlib,60\n")
    rep = check_benchmark(str(out))
    assert not rep.ok and any("none.onnx" in p for p in rep.problems)


def test_calibration_in_a_pool_equals_the_one_in_process(tmp_path, tiny_net, two_cells):
    # (the Dask executor is the same run layer: tests/checker/test_batch.py, tests/reach)
    from reach.systems import taxinet
    from vnngen.calibration import calibrate
    from vnngen.models import load_models

    system = taxinet()
    models = load_models(str(two_cells), system.grid).select([5000, 5001])

    def entries(**where) -> list[dict]:
        got = calibrate(models, str(tiny_net), system.contract, 20.0, 20.0, log=lambda s: None,
                        **where)
        for e in got:                      # everything but the seconds
            for key in ("gamma_check", "proof"):
                e.get(key, {}).pop("seconds", None)
        return got

    local = entries(workers=1)
    assert [e["id"] for e in local] == ["cell_5000", "cell_5001"]
    assert local[0]["witness"] is not None and local[1]["proven_box"] is not None
    assert entries(workers=2) == local
