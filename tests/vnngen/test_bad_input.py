"""`vnngen export` on bad input and faults: one line, exit 2 (130 on Ctrl-C), nothing written."""
from __future__ import annotations

import errno
import hashlib
import os

import pytest

import vnngen.layout as layout
from reach.store.run_store import RunStore
from tests.vnngen.conftest import make_mlp, synthetic_models
from vnngen.cli import main


def _err(capsys, *needles):
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("vnngen: error: "), err
    assert "Traceback" not in err and "(fix: " in err
    for n in needles:
        assert n in err, err
    return err


@pytest.fixture
def run_dir(tmp_path, tiny_net):
    run = tmp_path / "run"
    with RunStore.open(str(run), create=True) as st:
        st.set_meta({"system": "taxinet", "grid": [128, 128], "network": str(tiny_net),
                     "network_sha256": hashlib.sha256(tiny_net.read_bytes()).hexdigest()})
        for m in synthetic_models([5, 6]):
            st.put_cell(int(m["id"].split("_")[1]), m, "h")
    return run


def test_network_other_than_the_runs_is_refused(tmp_path, run_dir, tiny_net, capsys):
    other = make_mlp(tmp_path / "other.onnx", seed=7)
    out = tmp_path / "b"
    assert main(["export", "--run", str(run_dir), "--network", str(other), "--out", str(out),
                 "--no-progress"]) == 2
    _err(capsys, "other.onnx", "--network is not the run's network", "tiny.onnx")
    assert not out.exists()
    copy = tmp_path / "copy.onnx"                        # the same bytes elsewhere: accepted
    copy.write_bytes(tiny_net.read_bytes())
    assert main(["export", "--run", str(run_dir), "--network", str(copy), "--out", str(out),
                 "--no-progress"]) == 0


def test_ctrl_c_exits_130_and_leaves_nothing(tmp_path, models_file, tiny_net, capsys,
                                             monkeypatch):
    def interrupted(*a, **kw):
        raise KeyboardInterrupt

    monkeypatch.setattr(layout, "_write", interrupted)
    out = tmp_path / "b"
    assert main(["export", "--models", str(models_file), "--network", str(tiny_net), "--out",
                 str(out), "--no-progress"]) == 130
    assert "interrupted" in capsys.readouterr().err
    assert sorted(os.listdir(tmp_path)) == ["models.json", "tiny.onnx"]


@pytest.mark.parametrize("after", [0, 3])
def test_disk_full_is_one_line_and_leaves_nothing(tmp_path, models_file, tiny_net, capsys,
                                                  monkeypatch, after):
    real, calls = layout._write, {"n": 0}

    def full(path, data, compress):
        calls["n"] += 1
        if calls["n"] > after:
            with open(path, "wb") as fh:
                fh.write(data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device", path)
        return real(path, data, compress)

    monkeypatch.setattr(layout, "_write", full)
    out = tmp_path / "b"
    assert main(["export", "--models", str(models_file), "--network", str(tiny_net), "--out",
                 str(out), "--no-progress", "--form", "percell"]) == 2
    _err(capsys, "No space left on device", "free disk space")
    assert sorted(os.listdir(tmp_path)) == ["models.json", "tiny.onnx"]


@pytest.mark.parametrize("grid, needle", [("8", "has 1 size(s)"), ("8x8x8", "has 3 size(s)"),
                                          ("99999999999x2", "memory"), ("\uff18x8", "bad grid")])
def test_bad_grid(tmp_path, models_file, tiny_net, capsys, grid, needle):
    assert main(["export", "--models", str(models_file), "--network", str(tiny_net), "--out",
                 str(tmp_path / "b"), "--grid", grid, "--no-progress"]) == 2
    _err(capsys, "--grid", needle)
    assert not (tmp_path / "b").exists()
