"""Benchmark folders: layout, gzip, check, generate_properties.py, and atomic failure."""
from __future__ import annotations

import gzip
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import vnngen.layout as layout
from reach.systems import taxinet
from tests.vnngen.conftest import synthetic_models
from vnngen.check import check_benchmark
from checker.errors import InputError
from vnngen.layout import ExportOptions, export_benchmark
from vnngen.models import Domain, load_models
from vnngen.network import Form

SYS = taxinet()


def _models(tmp_path, cells):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(synthetic_models(cells)))
    return load_models(str(p), SYS.grid).select(None)


@pytest.mark.parametrize("form", list(Form))
@pytest.mark.parametrize("gz", [False, True])
def test_export_and_check(tmp_path, tiny_net, form, gz):
    models = _models(tmp_path, [0, 77, 1290, 16383])
    out = tmp_path / "bench"
    s = export_benchmark(models, SYS, str(tiny_net), str(out),
                         ExportOptions(form=form, gzip=gz, timeout_s=60))
    per_cell = form in (Form.PERCELL, Form.PORTABLE)
    assert s.n_instances == 4 and s.n_networks == (4 if per_cell else 1)
    names = sorted(os.listdir(out))
    assert names == [".vnngen-export.json", "README.md", "generate_properties.py",
                     "instances.csv", "models.json", "onnx", "pool.csv", "vnnlib"]
    rows = [r.split(",") for r in (out / "instances.csv").read_text().splitlines()]
    assert len(rows) == 4 and all(len(r) == 3 and r[2] == "60" for r in rows)
    for net, prop, _ in rows:
        assert (out / (net + ".gz" if gz else net)).is_file()
        assert (out / (prop + ".gz" if gz else prop)).is_file()
    rep = check_benchmark(str(out))
    assert rep.ok, rep.problems
    assert rep.n_properties == 4 and rep.parser == "checker.io.vnnlib"
    # the competition readers' conventions: the tool-portable forms pass, the others do not
    assert (not rep.portability) == per_cell, rep.portability[:2]
    # models.json rebuilds the same cells
    again = load_models(str(out / "models.json"), SYS.grid)
    assert sorted(again.models) == [0, 77, 1290, 16383]
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".bench")]


def test_gzip_is_reproducible(tmp_path, tiny_net):
    models = _models(tmp_path, [5, 6])
    for name in ("a", "b"):
        export_benchmark(models, SYS, str(tiny_net), str(tmp_path / name),
                         ExportOptions(gzip=True))
    for rel in ("vnnlib/cell_5.vnnlib.gz", "onnx/tiny_skip.onnx.gz"):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes()
    assert gzip.decompress((tmp_path / "a/vnnlib/cell_5.vnnlib.gz").read_bytes()).startswith(b";")


def test_generate_properties_seeded(tmp_path, tiny_net):
    """Same seed: identical files twice; another seed: another selection; sum <= 6 h."""
    models = _models(tmp_path, list(range(0, 16384, 300)))        # 55 cells x 900 s > 6 h
    out = tmp_path / "bench"
    export_benchmark(models, SYS, str(tiny_net), str(out), ExportOptions(timeout_s=900))
    script = str(out / "generate_properties.py")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}

    def run(seed):
        # as the competition runs it: from the folder itself, beside its onnx/ directory
        r = subprocess.run([sys.executable, "generate_properties.py", str(seed)],
                           capture_output=True, text=True, env=env, cwd=str(out))
        assert r.returncode == 0, r.stderr
        return (out / "instances.csv").read_bytes()

    a1, a2, b = run(1), run(1), run(2)
    assert a1 == a2 and a1 != b
    rows = a1.decode().splitlines()
    assert len(rows) == 24 and sum(float(r.split(",")[2]) for r in rows) <= 21600
    pool = (out / "pool.csv").read_text().splitlines()
    assert set(rows) <= set(pool) and len(pool) == 55
    assert check_benchmark(str(out)).ok
    bad = subprocess.run([sys.executable, "-I", script, "x"], capture_output=True, text=True,
                         env=env)
    assert bad.returncode == 2 and "usage" in bad.stderr


def test_generate_properties_uses_numpy_and_onnx_only():
    from pathlib import Path
    src = Path(layout.genprops.__file__).read_text()
    imports = {ln.split()[1].split(".")[0] for ln in src.splitlines()
               if ln.startswith(("import ", "from "))}
    assert imports <= {"__future__", "csv", "gzip", "os", "sys", "numpy", "onnx"}


def test_failed_export_leaves_nothing(tmp_path, tiny_net, monkeypatch):
    models = _models(tmp_path, [1, 2, 3])
    calls = {"n": 0}
    real = layout._write

    def flaky(path, data, compress):
        calls["n"] += 1
        if calls["n"] == 3:
            raise OSError("disk full (simulated)")
        return real(path, data, compress)

    monkeypatch.setattr(layout, "_write", flaky)
    with pytest.raises(OSError, match="simulated"):
        export_benchmark(models, SYS, str(tiny_net), str(tmp_path / "bench"), ExportOptions())
    assert sorted(os.listdir(tmp_path)) == ["m.json", "tiny.onnx"]


def test_existing_folder_needs_force(tmp_path, tiny_net):
    models = _models(tmp_path, [1])
    out = tmp_path / "bench"
    out.mkdir()
    (out / "keep.txt").write_text("x")
    with pytest.raises(InputError, match="output folder exists"):
        export_benchmark(models, SYS, str(tiny_net), str(out), ExportOptions())
    assert os.listdir(out) == ["keep.txt"]
    with pytest.raises(InputError, match="has no .vnngen-export.json"):   # not ours: refused
        export_benchmark(models, SYS, str(tiny_net), str(out), ExportOptions(), force=True)
    assert os.listdir(out) == ["keep.txt"]
    (out / "keep.txt").unlink()
    out.rmdir()
    export_benchmark(models, SYS, str(tiny_net), str(out), ExportOptions())
    export_benchmark(models, SYS, str(tiny_net), str(out), ExportOptions(), force=True)
    assert (out / "instances.csv").exists()
    assert sorted(os.listdir(tmp_path)) == ["bench", "m.json", "tiny.onnx"]


def test_check_reports_problems(tmp_path, tiny_net):
    models = _models(tmp_path, [1, 2])
    out = tmp_path / "bench"
    export_benchmark(models, SYS, str(tiny_net), str(out), ExportOptions(form=Form.PERCELL))
    os.remove(out / "vnnlib" / "cell_2.vnnlib")
    (out / "vnnlib" / "cell_1.vnnlib").write_text("(declare-const X_0 Real)\n(assert (<= X_0")
    with open(out / "instances.csv", "a") as fh:
        fh.write("onnx/none.onnx,vnnlib/cell_1.vnnlib,30000\n")
    rep = check_benchmark(str(out))
    text = "\n".join(rep.problems)
    assert "cell_2.vnnlib: property missing" in text
    assert "cell_1.vnnlib: does not parse" in text
    assert "none.onnx: network missing" in text
    assert "timeouts sum to" in text


def test_options_validated():
    with pytest.raises(InputError, match="timeout must be in"):
        ExportOptions(timeout_s=0)
    with pytest.raises(InputError, match="seed must be"):
        ExportOptions(seed=-1)
    assert ExportOptions().form is Form.SKIP and ExportOptions().domain is Domain.GAMMA
    assert np.isclose(ExportOptions().timeout_s, 120)
