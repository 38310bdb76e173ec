"""VNN-COMP scripts: result-file format, atomic writes, .gz inputs, the network cache, errors."""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from checker.io.network_cache import (CacheMismatch, cache_key, load_cached,
                                      load_network_cached, store)
from checker.io.onnx_graph import load_network
from checker.vnncomp import format_result, write_result
from tests.checker.frontend_nets import onnxruntime_y, write_net, write_prop

SCRIPTS = Path(__file__).resolve().parents[2] / "checker" / "vnncomp"


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CHECKER_CACHE_DIR", str(tmp_path / "cache"))


def _sh(script, *args, timeout=180):
    return subprocess.run(["bash", str(SCRIPTS / script), *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, env=os.environ.copy())


def _parse_sat(text):
    """{name: value} of a sat result file's counterexample (the competition's format)."""
    lines = text.splitlines()
    assert lines[0] == "sat" and lines[1].startswith("((") and lines[-1].endswith("))")
    body = " ".join(lines[1:]).strip()[1:-1]
    pairs = [p.strip("() ").split() for p in body.split(")") if p.strip()]
    return {k: float(v) for k, v in pairs}


# The organisers' harness and scoring, restated (read from the vnncomp benchmarks repositories'
# ``run_single_instance.sh`` and the results repositories' ``SCORING/settings.py`` and
# ``process_results.py``, not copied): the harness writes ``no_result_in_file`` into the result
# file, runs ``run_instance.sh v1 CATEGORY ONNX VNNLIB RESULTS TIMEOUT`` under a hard kill, and
# records ``run_instance_timeout`` for exit 124, ``error_exit_code_N`` for any other non-zero
# exit, else the file's first line with its whitespace removed (``no_result_in_file`` when
# empty). Scoring lower-cases that word and maps it by prefix (unsat -> holds, sat -> violated,
# no_result_in_file -> unknown, run_instance_timeout -> timeout, error_exit_code_ -> error) and
# stops on any word outside holds, violated, timeout, error, unknown.
_SUBSTITUTIONS = [("unsat", "holds"), ("sat", "violated"), ("no_result_in_file", "unknown"),
                  ("run_instance_timeout", "timeout"), ("error_exit_code_", "error")]


def _scored(returncode: int, result_file) -> str:
    """The word the harness records and scoring keeps for one run of run_instance.sh."""
    if returncode == 124:
        word = "run_instance_timeout"
    elif returncode != 0:
        word = f"error_exit_code_{returncode}"
    else:
        lines = Path(result_file).read_text().splitlines()
        word = ("".join(lines[0].split()) if lines else "") or "no_result_in_file"
    word = word.lower()
    for prefix, to in _SUBSTITUTIONS:
        if word.startswith(prefix):
            word = to
            break
    assert word in ("holds", "violated", "timeout", "error", "unknown"), word
    return word


def test_format_result():
    assert format_result("unsat", None) == "unsat\n"
    assert format_result("timeout", None) == "timeout\n"
    text = format_result("sat", ([0.1, -2.0], [1e-30]))
    assert text == "sat\n((X_0 0.1)\n (X_1 -2.0)\n (Y_0 1e-30))\n"
    assert _parse_sat(text) == {"X_0": 0.1, "X_1": -2.0, "Y_0": 1e-30}
    with pytest.raises(ValueError):
        format_result("sat", None)


def test_write_result_is_atomic_and_leaves_no_temp(tmp_path):
    p = tmp_path / "res.txt"
    p.write_text("old")
    write_result(str(p), "unsat\n")
    assert p.read_text() == "unsat\n" and os.listdir(tmp_path) == ["res.txt"]


@pytest.mark.parametrize("gz", [False, True])
def test_run_instance_sat_writes_every_input_and_output(tmp_path, gz):
    net = write_net(tmp_path / "n.onnx", gz=gz)
    prop = write_prop(tmp_path / "p.vnnlib", "joint_sat", gz=gz)
    res = tmp_path / "out" / "res.txt"
    res.parent.mkdir()
    assert _sh("prepare_instance.sh", "v1", "test", net, prop).returncode == 0
    proc = _sh("run_instance.sh", "v1", "test", net, prop, res, 60)
    assert proc.returncode == 0, proc.stderr
    vals = _parse_sat(res.read_text())
    assert _scored(proc.returncode, res) == "violated"
    assert sorted(vals) == ["X_0", "X_1", "Y_0"]
    x = np.array([vals["X_0"], vals["X_1"]])
    assert np.all(np.abs(x) <= 1) and vals["Y_0"] == onnxruntime_y(net, x)[0]
    assert vals["Y_0"] - x.sum() >= 1.999999
    assert os.listdir(res.parent) == ["res.txt"]


def test_run_instance_unsat_and_stale_result_replaced(tmp_path):
    net, prop = write_net(tmp_path / "n.onnx"), write_prop(tmp_path / "p.vnnlib", "joint_unsat")
    res = tmp_path / "res.txt"
    res.write_text("sat\n")
    proc = _sh("run_instance.sh", "v1", "test", net, prop, res, 60)
    assert proc.returncode == 0 and res.read_text() == "unsat\n", proc.stderr
    assert _scored(proc.returncode, res) == "holds"


@pytest.mark.parametrize("net_kind, prop, message", [
    ("ok", "malformed", "malformed comparison"),
    ("unsupported", "sat", "unsupported operator Softmax"),
    ("nan", "sat", "NaN or infinite weights"),
    ("ok", "three_inputs", "declares 3 inputs"),
    ("ok", "empty_box", "empty input box"),
])
def test_run_instance_bad_input_writes_error(tmp_path, net_kind, prop, message):
    net, p = write_net(tmp_path / "n.onnx", net_kind), write_prop(tmp_path / "p.vnnlib", prop)
    res = tmp_path / "res.txt"
    proc = _sh("run_instance.sh", "v1", "test", net, p, res, 30)
    assert proc.returncode == 2 and res.read_text() == "error\n"
    assert _scored(proc.returncode, res) == "error"
    assert proc.stderr.count("\n") == 1 and message in proc.stderr
    assert "Traceback" not in proc.stderr
    prep = _sh("prepare_instance.sh", "v1", "test", net, p)
    assert prep.returncode == 1 and message in prep.stderr and "Traceback" not in prep.stderr


@pytest.mark.parametrize("script, args, message", [
    ("run_instance.sh", ["v1", "c", "a"], "usage: run_instance.sh"),
    ("prepare_instance.sh", ["v0", "c", "a", "b"], "expected interface version v1"),
    ("install_tool.sh", ["v2"], "expected interface version v1"),
    ("install_tool.sh", [], "usage: install_tool.sh v1"),
])
def test_script_argument_errors(script, args, message):
    proc = _sh(script, *args)
    assert proc.returncode == 2 and message in proc.stderr


@pytest.mark.parametrize("version, timeout, message", [
    ("v2", "60", "expected interface version v1, got 'v2'"),
    ("", "60", "expected interface version v1, got ''"),
    ("v1", "soon", "TIMEOUT must be a finite number of seconds > 0, got 'soon'"),
    ("v1", "-1", "got '-1'"), ("v1", "0", "got '0'"), ("v1", "nan", "got 'nan'"),
    ("v1", "NaN", "got 'NaN'"), ("v1", "inf", "got 'inf'"), ("v1", "1e400", "got '1e400'"),
    ("v1", "0x10", "got '0x10'"), ("v1", "\uff16\uff10", "TIMEOUT must be"),
    ("v1", "", "got ''"), ("v1", "1e", "got '1e'"), ("v1", "x" * 400, "got 'xxxxxxxxxxxx"),
])
def test_a_run_that_cannot_start_leaves_error_and_exits_2(tmp_path, version, timeout, message):
    """One line on stderr, exit 2, and `error` in the result file instead of what was there."""
    net, prop = write_net(tmp_path / "n.onnx"), write_prop(tmp_path / "p.vnnlib", "sat")
    res = tmp_path / "out.txt"
    res.write_text("no_result_in_file\n")            # as the harness leaves it before the run
    proc = _sh("run_instance.sh", version, "test", net, prop, res, timeout)
    assert proc.returncode == 2 and _scored(proc.returncode, res) == "error"
    assert res.read_text() == "error\n"
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and message in err and "(fix: " in err, err
    assert len(err) < 300
    assert sorted(os.listdir(tmp_path)) == ["n.onnx", "out.txt", "p.vnnlib"]   # no temp file


def test_a_run_that_cannot_start_without_a_writable_result_path(tmp_path):
    """RESULTS a folder, or in a missing folder: still one line and exit 2, nothing written."""
    net, prop = write_net(tmp_path / "n.onnx"), write_prop(tmp_path / "p.vnnlib", "sat")
    (tmp_path / "dir").mkdir()
    for res in (tmp_path / "dir", tmp_path / "none" / "r.txt"):
        proc = _sh("run_instance.sh", "v2", "t", net, prop, res, 60)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1
    assert os.listdir(tmp_path / "dir") == [] and not (tmp_path / "none").exists()


def test_scripts_are_valid_bash():
    for s in SCRIPTS.glob("*.sh"):
        assert subprocess.run(["bash", "-n", str(s)]).returncode == 0, s


def test_results_folder_missing_is_an_input_error(tmp_path):
    net, prop = write_net(tmp_path / "n.onnx"), write_prop(tmp_path / "p.vnnlib", "sat")
    proc = _sh("run_instance.sh", "v1", "t", net, prop, tmp_path / "no" / "res.txt", 30)
    assert proc.returncode == 2 and "folder of the result file does not exist" in proc.stderr


# --------------------------------------------------------------------------------------------
# The converted-network cache


def test_cache_round_trip_is_bit_exact(tmp_path):
    net_path = write_net(tmp_path / "n.onnx")
    net = load_network(net_path)
    key = cache_key(net_path)
    assert load_cached(net_path, key) is None
    store(net, key)
    back = load_cached(net_path, key)
    assert back.path == net_path and back.input_shape == net.input_shape
    assert [type(n) for n in back.nodes] == [type(n) for n in net.nodes]
    x = np.random.default_rng(0).uniform(-2, 2, (50, 2))
    assert np.array_equal(back.evaluate(x), net.evaluate(x))


def test_cache_key_follows_the_file_content(tmp_path):
    a = write_net(tmp_path / "a.onnx")
    b = write_net(tmp_path / "b.onnx", "nan")
    assert cache_key(a) != cache_key(b)
    assert cache_key(a) == cache_key(write_net(tmp_path / "c.onnx"))   # same bytes, same key
    load_network_cached(a)
    os.replace(b, a)                          # new content under the old name: not served stale
    with pytest.raises(Exception, match="NaN"):
        load_network_cached(a)


def test_damaged_cache_entry_is_rebuilt(tmp_path):
    p = write_net(tmp_path / "n.onnx")
    load_network_cached(p)
    (entry,) = (tmp_path / "cache").iterdir()
    entry.write_bytes(b"garbage")
    with pytest.raises(CacheMismatch, match="unreadable"):
        load_cached(p)
    assert load_network_cached(p).n_inputs == 2
    assert load_cached(p) is not None


def test_hard_guard_writes_timeout_when_the_process_overstays(tmp_path, monkeypatch):
    hang = tmp_path / "hang.sh"
    hang.write_text("#!/bin/sh\nexec sleep 60\n")
    hang.chmod(0o755)
    monkeypatch.setenv("CHECKER_PYTHON", str(hang))       # a "python" that never answers
    res = tmp_path / "res.txt"
    proc = _sh("run_instance.sh", "v1", "t", "n.onnx", "p.vnnlib", res, 0.5, timeout=30)
    assert proc.returncode == 0 and res.read_text() == "timeout\n"
    assert _scored(proc.returncode, res) == "timeout"
    assert sorted(os.listdir(tmp_path)) == ["hang.sh", "res.txt"]


def test_a_crashing_checker_still_leaves_a_result_file(tmp_path, monkeypatch):
    crash = tmp_path / "crash.sh"
    crash.write_text("#!/bin/sh\necho 'Traceback (most recent call last):' >&2\nexit 1\n")
    crash.chmod(0o755)
    monkeypatch.setenv("CHECKER_PYTHON", str(crash))
    res = tmp_path / "res.txt"
    proc = _sh("run_instance.sh", "v1", "t", "n.onnx", "p.vnnlib", res, 10)
    assert proc.returncode == 1 and res.read_text() == "error\n"
    assert _scored(proc.returncode, res) == "error"
    assert "without a result" in proc.stderr
    assert sorted(os.listdir(tmp_path)) == ["crash.sh", "res.txt"]


@pytest.mark.parametrize("outputs", [
    "",                                                                    # no output constraint
    "(assert (or (and (>= X_0 0) (<= X_0 1)) (and (>= X_0 -1) (<= X_0 0))))\n",  # over X only
])
def test_property_without_output_constraint_is_sat_with_a_confirmed_point(tmp_path, outputs):
    """Its violation set is the whole box, so any input of the box is a counterexample."""
    from tests.checker.frontend_nets import BOX, HEAD
    net = write_net(tmp_path / "n.onnx")
    prop = tmp_path / "p.vnnlib"
    prop.write_text(HEAD + BOX + outputs)
    res = tmp_path / "res.txt"
    proc = _sh("run_instance.sh", "v1", "t", net, prop, res, 30)
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr
    vals = _parse_sat(res.read_text())
    x = np.array([vals["X_0"], vals["X_1"]])
    assert np.all(np.abs(x) <= 1) and vals["Y_0"] == onnxruntime_y(net, x)[0]
