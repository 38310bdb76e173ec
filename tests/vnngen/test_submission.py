"""``python -m vnngen.submission``: a small, checked, rebuildable benchmark folder."""
from __future__ import annotations

import pytest

from tests.conftest import PAPER_ONNX, SHARED
from vnngen.check import check_benchmark
from vnngen.errors import InputError
from vnngen.submission import main, sample_cells


def test_sample_cells_seeded():
    a = sample_cells(list(range(1000)), 10, 0)
    assert a == sample_cells(list(range(1000)), 10, 0)
    assert a != sample_cells(list(range(1000)), 10, 1)
    assert a == sorted(a) and len(set(a)) == 10
    assert sample_cells([3, 1], 10, 0) == [1, 3]
    with pytest.raises(InputError, match="--cells must be"):
        sample_cells([1], 0, 0)


def test_submission_from_models(tmp_path, models_file, tiny_net, capsys):
    out = tmp_path / "sub"
    assert main(["--out", str(out), "--models", str(models_file), "--network", str(tiny_net),
                 "--cells", "5", "--timeout", "600"]) == 0
    assert "5 instances" in capsys.readouterr().out
    rep = check_benchmark(str(out))
    assert rep.ok and rep.n_pool == 5 and rep.timeout_sum_s == 3000
    first = (out / "instances.csv").read_bytes()
    assert main(["--out", str(out), "--models", str(models_file), "--network", str(tiny_net),
                 "--cells", "5", "--timeout", "600"]) == 0       # rebuilds in place
    assert (out / "instances.csv").read_bytes() == first


@pytest.mark.shared
def test_submission_paper_cells(tmp_path):
    paper = SHARED / "taxinet" / "paper_cells.json"
    if not paper.exists():
        pytest.skip("../shared absent")
    out = tmp_path / "sub"
    assert main(["--out", str(out), "--models", str(paper), "--network", str(PAPER_ONNX)]) == 0
    assert check_benchmark(str(out)).n_pool == 10


def test_submission_computes_its_sample(tmp_path, tiny_net, capsys):
    """No --run/--models: reach runs on the sampled cells, then the export (2 cells, tiny net)."""
    out, work = tmp_path / "sub", tmp_path / "work"
    assert main(["--out", str(out), "--network", str(tiny_net), "--cells", "2", "--work",
                 str(work), "--no-progress"]) == 0
    rep = check_benchmark(str(out))
    assert rep.ok and rep.n_pool == 2
    assert (work / "reach.sqlite").is_file()


def test_submission_bad_run(tmp_path, capsys):
    assert main(["--out", str(tmp_path / "s"), "--run", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "none" in err and "fix:" in err
