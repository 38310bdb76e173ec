"""`checker verify` / `checker batch` in-process: verdicts, --json, exit codes, one-line errors."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from checker.cli import main
from tests.checker.frontend_nets import onnxruntime_y, write_net, write_prop


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path / "cache"))


@pytest.fixture
def net(tmp_path):
    return write_net(tmp_path / "net.onnx")


def _run(capsys, *argv):
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


@pytest.mark.parametrize("prop, verdict", [("sat", "sat"), ("unsat", "unsat"),
                                           ("joint_sat", "sat"), ("joint_unsat", "unsat")])
def test_verify_prints_the_verdict(tmp_path, capsys, net, prop, verdict):
    rc, out, err = _run(capsys, "verify", net, write_prop(tmp_path / f"{prop}.vnnlib", prop),
                        "--timeout", 60)
    assert (rc, out, err) == (0, verdict + "\n", "")


def test_verify_json_counterexample_is_confirmed_independently(tmp_path, capsys, net):
    rc, out, _ = _run(capsys, "verify", net, write_prop(tmp_path / "p.vnnlib", "joint_sat"),
                      "--json")
    assert rc == 0
    obj = json.loads(out)
    assert set(obj) == {"result", "seconds", "counterexample"} and obj["result"] == "sat"
    x, y = np.array(obj["counterexample"]["X"]), np.array(obj["counterexample"]["Y"])
    assert x.shape == (2,) and y.shape == (1,) and np.all(np.abs(x) <= 1)
    assert np.array_equal(y, onnxruntime_y(net, x))          # the reported Y is the network's
    assert y[0] - x[0] - x[1] >= 1.999999                      # and it violates the property
    assert obj["seconds"] > 0


def test_verify_json_unsat_has_null_counterexample(tmp_path, capsys, net):
    rc, out, _ = _run(capsys, "verify", net, write_prop(tmp_path / "p.vnnlib", "unsat"),
                      "--json", "--device", "cpu", "--seed", 3)
    assert rc == 0 and json.loads(out)["counterexample"] is None


def test_gzipped_inputs(tmp_path, capsys):
    net = write_net(tmp_path / "n.onnx", gz=True)
    rc, out, _ = _run(capsys, "verify", net, write_prop(tmp_path / "p.vnnlib", "sat", gz=True))
    assert (rc, out) == (0, "sat\n")


@pytest.mark.parametrize("net_kind, prop, message", [
    ("unsupported", "sat", "unsupported operator Softmax"),
    ("nan", "sat", "NaN or infinite weights"),
    ("ok", "malformed", "p.vnnlib:5:9: malformed comparison: '>=' has 1 argument"),
    ("ok", "three_inputs", "declares 3 inputs (X_0..X_2) but the network n.onnx has 2"),
    ("ok", "empty_box", "empty input box: X_0 >= 1.0"),
])
def test_bad_input_is_one_line_exit_2(tmp_path, capsys, net_kind, prop, message):
    net = write_net(tmp_path / "n.onnx", net_kind)
    rc, out, err = _run(capsys, "verify", net, write_prop(tmp_path / "p.vnnlib", prop))
    assert rc == 2 and out == ""
    assert err.startswith("checker: error: ") and message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err and "(fix: " in err


@pytest.mark.parametrize("argv, message", [
    (["verify", "missing.onnx", "p.vnnlib"], "file not found"),
    (["verify", "only_one.onnx"], "expected MODEL.onnx PROP.vnnlib, got 1"),
    (["verify", "a", "b", "--timeout", "-1"], "--timeout: option timeout_s must be a number > 0"),
    (["verify", "a", "b", "--pgd-restarts", "0"], "--pgd-restarts: option pgd_restarts"),
    (["verify", "cell_1", "cell_2", "--bench", "."], "give one cell id, got 2"),
    (["batch", "nope.csv"], "nope.csv: file not found"),
])
def test_usage_errors_are_one_line(tmp_path, capsys, argv, message):
    if argv[-1] == "p.vnnlib":
        argv[-1] = write_prop(tmp_path / "p.vnnlib", "sat")
    rc, out, err = _run(capsys, *argv)
    assert rc == 2 and message in err and err.count("\n") == 1, err


def test_help_teaches_every_command(capsys):
    rc, out, _ = _run(capsys, "--help")
    assert rc == 0 and "checker verify cell_123 --bench DIR" in out and "checker batch" in out
    rc, out, _ = _run(capsys, "verify", "--help")
    assert rc == 0 and "--bench" in out and "--run" in out and "--falsify-samples" in out
    assert _run(capsys, "frobnicate")[0] == 2                 # argparse usage error


def _bench(tmp_path):
    """A vnngen-shaped benchmark folder: onnx/, vnnlib/cell_<k>.vnnlib(.gz), csv, models.json."""
    d = tmp_path / "bench"
    (d / "onnx").mkdir(parents=True)
    (d / "vnnlib").mkdir()
    write_net(d / "onnx" / "net.onnx", gz=True)
    write_prop(d / "vnnlib" / "cell_5.vnnlib", "sat", gz=True)
    write_prop(d / "vnnlib" / "cell_6.vnnlib", "unsat")
    rows = "onnx/net.onnx,vnnlib/cell_5.vnnlib,30\nonnx/net.onnx,vnnlib/cell_6.vnnlib,30\n"
    (d / "pool.csv").write_text(rows)
    (d / "instances.csv").write_text(rows.splitlines()[1] + "\n")
    (d / "models.json").write_text(json.dumps([{"id": "cell_5", "index": [1, 1]},
                                               {"id": "cell_6", "index": [1, 2]}]))
    return d


@pytest.mark.parametrize("cell, verdict", [("cell_5", "sat"), ("cell_1_1", "sat"),
                                           ("6", "unsat"), ("cell_1_2", "unsat")])
def test_verify_cell_in_a_benchmark_folder(tmp_path, capsys, cell, verdict):
    rc, out, err = _run(capsys, "verify", cell, "--bench", _bench(tmp_path))
    assert (rc, out) == (0, verdict + "\n"), err


@pytest.mark.parametrize("cell, message", [("cell_7", "cell_7 has no instance"),
                                           ("cell_3_3", "no cell with index [3, 3]"),
                                           ("cellX", "unknown cell id 'cellX'")])
def test_verify_cell_errors(tmp_path, capsys, cell, message):
    rc, _, err = _run(capsys, "verify", cell, "--bench", _bench(tmp_path))
    assert rc == 2 and message in err and err.count("\n") == 1


def test_verify_cell_from_a_run_uses_vnngen_in_memory(tmp_path, capsys, net, monkeypatch):
    import vnngen.query
    from checker.io.vnnlib import read_vnnlib
    seen = {}

    class Bundle:
        cell, network_path = "cell_9", net
        spec = read_vnnlib(write_prop(tmp_path / "q.vnnlib", "joint_unsat"))

    def fake(cell, run):
        seen.update(cell=cell, run=run)
        return Bundle
    monkeypatch.setattr(vnngen.query, "query_for_cell", fake)
    (tmp_path / "run").mkdir()
    rc, out, err = _run(capsys, "verify", "cell_9", "--run", tmp_path / "run")
    assert (rc, out) == (0, "unsat\n"), err
    assert seen == {"cell": "cell_9", "run": str(tmp_path / "run")}


def test_verify_cell_from_a_run_reports_vnngen_errors_as_one_line(tmp_path, capsys):
    (tmp_path / "run").mkdir()          # an empty folder is not a reach run
    rc, _, err = _run(capsys, "verify", "cell_9", "--run", tmp_path / "run")
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err, err


def _csv(tmp_path, props):
    d = tmp_path / "suite"
    d.mkdir()
    write_net(d / "net.onnx")
    lines = []
    for k, p in enumerate(props):
        write_prop(d / f"p{k}.vnnlib", p)
        lines.append(f"net.onnx,p{k}.vnnlib,30")
    (d / "instances.csv").write_text("\n".join(lines) + "\n")
    return d / "instances.csv"


def test_batch_lines_and_summary(tmp_path, capsys):
    rc, out, err = _run(capsys, "batch", _csv(tmp_path, ["sat", "unsat", "joint_unsat"]))
    lines = out.splitlines()
    assert rc == 0 and err == "" and len(lines) == 4
    assert lines[0].startswith("[1/3] sat ") and lines[0].endswith("net.onnx  p0.vnnlib")
    assert lines[1].startswith("[2/3] unsat ") and lines[2].startswith("[3/3] unsat ")
    assert lines[3].startswith("3 instances: 1 sat, 2 unsat, 0 timeout, 0 unknown, 0 error;")


def test_batch_json_and_bad_rows(tmp_path, capsys):
    rc, out, err = _run(capsys, "batch", _csv(tmp_path, ["sat", "malformed", "unsat"]),
                        "--json", "--timeout", 20)
    objs = [json.loads(line) for line in out.splitlines()]
    assert rc == 2 and [o.get("result") for o in objs[:3]] == ["sat", "error", "unsat"]
    assert objs[0]["counterexample"]["Y"] and objs[2]["counterexample"] is None
    assert objs[3]["summary"]["instances"] == 3 and objs[3]["summary"]["error"] == 1
    assert err.count("\n") == 1 and "instances.csv:2:" in err and "malformed comparison" in err


@pytest.mark.parametrize("text, message", [
    ("net.onnx,p0.vnnlib\n", "instances.csv:1: expected 'onnx,vnnlib,timeout'"),
    ("net.onnx,p0.vnnlib,abc\n", "expected 'onnx,vnnlib,timeout'"),
    ("net.onnx,gone.vnnlib,5\n", "property 'gone.vnnlib' not found"),
    ("\n", "no instances listed"),
])
def test_batch_csv_errors(tmp_path, capsys, text, message):
    csv = _csv(tmp_path, ["sat"])
    csv.write_text(text)
    rc, out, err = _run(capsys, "batch", csv)
    assert rc == 2 and out == "" and message in err and err.count("\n") == 1, err


def test_console_script_bad_input_in_a_fresh_process(tmp_path):
    net = write_net(tmp_path / "n.onnx", "unsupported")
    proc = subprocess.run([sys.executable, "-m", "checker", "verify", net,
                           write_prop(tmp_path / "p.vnnlib", "sat")],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and "unsupported operator Softmax" in proc.stderr
    assert "node 'act' (Softmax)" in proc.stderr and "Traceback" not in proc.stderr


def test_config_file_then_flags(tmp_path, capsys, net):
    prop = write_prop(tmp_path / "p.vnnlib", "unsat")
    cfg = tmp_path / "opts.toml"
    cfg.write_text("timeout_s = 30\nfalsify_samples = 64\n")
    assert _run(capsys, "verify", net, prop, "--config", cfg)[:2] == (0, "unsat\n")
    (tmp_path / "o.json").write_text('{"falsify_samples": 8, "bogus": 1}')
    rc, _, err = _run(capsys, "verify", net, prop, "--config", tmp_path / "o.json")
    assert rc == 2 and "unknown option(s) ['bogus']" in err and "o.json" in err
    cfg.write_text("pgd_steps = -3\n")
    rc, _, err = _run(capsys, "verify", net, prop, "--config", cfg)
    assert rc == 2 and "opts.toml:--pgd-steps: option pgd_steps must be" in err
    cfg.write_text("pgd_steps = [\n")
    rc, _, err = _run(capsys, "verify", net, prop, "--config", cfg)
    assert rc == 2 and "cannot read the options file" in err and err.count("\n") == 1


def test_checker_command_runs_one_blas_thread_unless_told():
    """Set before numpy loads (the small products of the search run slower with a thread per
    core); a value in the environment is kept."""
    import os
    code = ("import os, sys; from checker.cli import _one_blas_thread; _one_blas_thread(); "
            "import numpy; print(os.environ.get('OPENBLAS_NUM_THREADS'))")
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.stdout.strip() == "1"
    out = subprocess.run([sys.executable, "-c", code], env=dict(env, OPENBLAS_NUM_THREADS="3"),
                         capture_output=True, text=True)
    assert out.stdout.strip() == "3"
