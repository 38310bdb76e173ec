"""`reach run` without --out writes to runs/<network stem>-<grid>[-<F>hz], as --help says."""
from __future__ import annotations

import math

from reach.cli.main import default_run_dir, main

FAST = ["--grid", "8x8", "--n-sims", "12", "--n-regression", "200", "--no-progress"]


def test_default_run_dir_names_network_grid_and_frequency():
    assert default_run_dir("/a/b/taxinet_default.onnx", (128, 128)) == \
        "runs/taxinet_default-128x128"
    assert default_run_dir("AllInOne.onnx.gz", (32, 32), math.inf) == "runs/AllInOne-32x32"
    assert default_run_dir("net.onnx", (16, 8), 10.0) == "runs/net-16x8-10hz"
    assert default_run_dir("net.onnx", (16, 8), 2.5) == "runs/net-16x8-2.5hz"


def test_run_without_out_writes_the_default_folder(tmp_path, tiny_onnx, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["run", "--network", str(tiny_onnx), "--cells", "27", *FAST]) == 0
    assert "-> runs/tiny-8x8" in capsys.readouterr().out
    assert (tmp_path / "runs" / "tiny-8x8" / "reach.sqlite").is_file()


def test_help_states_the_default(capsys):
    try:
        main(["run", "--help"])
    except SystemExit:
        pass
    text = " ".join(capsys.readouterr().out.split())
    assert "default runs/<network stem>-<grid>" in text and "runs/taxinet_default-128x128" in text
    assert "default: all cores" in text
