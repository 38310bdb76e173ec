"""`checker batch` on the run layer: the executor never changes a row; a killed batch resumes.

The Dask test uses a real ``LocalCluster`` of 2 worker processes (``--scheduler local:2``).
"""
from __future__ import annotations

import json

import pytest

import checker.instance
from checker.cli import main
from tests.checker.frontend_nets import write_net, write_prop

# distributed's scheduler leaves a listening socket to the garbage collector when a
# LocalCluster closes (a ResourceWarning, raised from a finalizer): its own, not ours
pytestmark = [pytest.mark.filterwarnings("ignore::ResourceWarning"),
              pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")]

PROPS = ["sat", "unsat", "malformed", "joint_sat", "joint_unsat", "unsat"]


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture
def suite(tmp_path):
    d = tmp_path / "suite"
    d.mkdir()
    write_net(d / "net.onnx")
    lines = []
    for k, p in enumerate(PROPS):
        write_prop(d / f"p{k}.vnnlib", p)
        lines.append(f"net.onnx,p{k}.vnnlib,30")
    (d / "instances.csv").write_text("\n".join(lines) + "\n")
    return d / "instances.csv"


def _batch(capsys, *argv) -> tuple[int, list[dict], str]:
    rc = main(["batch", *map(str, argv), "--json"])
    out, err = capsys.readouterr()
    return rc, [json.loads(line) for line in out.splitlines()], err


def _rows(objs: list[dict]) -> list[tuple]:
    """Everything of a row but its seconds."""
    return [(o["index"], o["onnx"], o["vnnlib"], o["result"], json.dumps(o["counterexample"]))
            for o in objs if "summary" not in o]


def test_pool_and_dask_give_the_local_result_row_by_row(suite, capsys):
    rc1, local, err1 = _batch(capsys, suite)
    rc2, pool, err2 = _batch(capsys, suite, "--workers", "2")
    rc3, dask, err3 = _batch(capsys, suite, "--scheduler", "local:2")
    assert rc1 == rc2 == rc3 == 2                       # the malformed row is an error
    assert [o["result"] for o in local[:-1]] == ["sat", "unsat", "error", "sat", "unsat",
                                                 "unsat"]
    assert _rows(local) == _rows(pool) == _rows(dask)  # csv order, whatever finished first
    assert local[-1]["summary"]["error"] == dask[-1]["summary"]["error"] == 1
    assert err1 == err2 == err3 and err1.count("\n") == 1 and "instances.csv:3:" in err1


def test_a_rerun_takes_the_finished_rows_from_the_results_file(suite, tmp_path, capsys):
    res = tmp_path / "results.jsonl"
    rc, first, _ = _batch(capsys, suite, "--results", res)
    stored = [json.loads(line) for line in res.read_text().splitlines()]
    assert rc == 2 and [r["index"] for r in stored] == list(range(1, len(PROPS) + 1))
    # as a batch killed after four rows leaves it; the rows kept are marked (seconds 123)
    res.write_text("".join(json.dumps({**r, "seconds": 123.0}) + "\n" for r in stored[:4]))
    rc, again, _ = _batch(capsys, suite, "--results", res)
    assert _rows(again) == _rows(first)
    assert [o["seconds"] == 123.0 for o in again[:-1]] == [True] * 4 + [False] * 2
    assert again[-1]["summary"]["from_results_file"] == 4
    assert len(res.read_text().splitlines()) == len(PROPS)
    # other options: nothing is taken from the file
    rc, other, _ = _batch(capsys, suite, "--results", res, "--seed", 7)
    assert other[-1]["summary"]["from_results_file"] == 0 and _rows(other) == _rows(first)
    assert not any(o["seconds"] == 123.0 for o in other[:-1])


def test_a_changed_property_file_is_decided_again(suite, tmp_path, capsys):
    res = tmp_path / "results.jsonl"
    _batch(capsys, suite, "--results", res)
    write_prop(suite.parent / "p1.vnnlib", "sat")       # was unsat
    rc, again, _ = _batch(capsys, suite, "--results", res)
    assert again[1]["result"] == "sat" and again[-1]["summary"]["from_results_file"] == 5


def test_ctrl_c_keeps_the_finished_rows(suite, tmp_path, capsys, monkeypatch):
    real = checker.instance.run_instance
    seen = []

    def interrupted_at_the_third(*a, **k):
        seen.append(1)
        if len(seen) == 3:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(checker.instance, "run_instance", interrupted_at_the_third)
    res = tmp_path / "results.jsonl"
    rc = main(["batch", str(suite), "--results", str(res)])
    out, err = capsys.readouterr()
    assert rc == 130 and "interrupted after 2 of 6" in err and "run again to resume" in err
    assert [json.loads(line)["index"] for line in res.read_text().splitlines()] == [1, 2]


def test_a_foreign_results_file_is_refused_and_left_alone(suite, tmp_path, capsys):
    res = tmp_path / "results.jsonl"
    res.write_text("onnx,vnnlib,result\n")
    rc = main(["batch", str(suite), "--results", str(res)])
    out, err = capsys.readouterr()
    assert rc == 2 and out == "" and err.count("\n") == 1
    assert "not a results file of `checker batch`" in err and "results.jsonl:1" in err
    assert res.read_text() == "onnx,vnnlib,result\n"


def test_bad_executor_flags_are_one_line(suite, capsys):
    for argv, msg in ((["--workers", "0"], "--workers must be >= 1"),
                      (["--scheduler", "local:x"], "bad --scheduler local:x")):
        rc = main(["batch", str(suite), *argv])
        out, err = capsys.readouterr()
        assert rc == 2 and out == "" and msg in err and err.count("\n") == 1, err
