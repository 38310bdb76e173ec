"""verify(): the linearizenn verdicts, counterexamples that reproduce, timeouts, bad input."""
from __future__ import annotations

import numpy as np
import pytest

from checker.confirm import confirm, run_onnx
from checker.errors import InputError
from checker.io.onnx_graph import load_network
from checker.options import VerifyOptions
from checker.spec import Disjunct, Query, Spec, Verdict
from checker.verify import verify
from tests.checker.nets import random_case
from tests.conftest import LINEARIZENN


def _instance(onnx_name: str, prop: str):
    from checker.io.vnnlib import read_vnnlib

    if not (LINEARIZENN / "onnx" / onnx_name).exists():
        pytest.skip("linearizenn not present")
    return (load_network(str(LINEARIZENN / "onnx" / onnx_name)),
            read_vnnlib(str(LINEARIZENN / "vnnlib" / prop)))


@pytest.mark.shared
def test_sat_instance_counterexample_reproduces():
    net, spec = _instance("AllInOne_10_10.onnx", "prop_10_10.vnnlib")
    res = verify(net, spec, VerifyOptions(timeout_s=60))
    assert res.verdict == Verdict.VIOLATED
    x, y = res.counterexample
    q = spec.queries[0]
    assert np.array_equal(run_onnx(net, x[None])[0], y)
    assert q.violated_at(x[None], y[None])[0]


@pytest.mark.shared
@pytest.mark.parametrize("onnx_name, prop", [("AllInOne_10_10.onnx", "prop_10_10_0.vnnlib"),
                                              ("AllInOne_120_120.onnx", "prop_120_120.vnnlib"),
                                              ("AllInOne_30_30.onnx", "prop_30_30_2.vnnlib")])
def test_unsat_instances_hold_and_are_not_contradicted(onnx_name, prop):
    net, spec = _instance(onnx_name, prop)
    res = verify(net, spec, VerifyOptions(timeout_s=120))
    assert res.verdict == Verdict.HOLDS
    q = spec.queries[0]
    x = q.input_box[:, 0] + np.random.default_rng(0).random((20000, 4)) * np.ptp(q.input_box, 1)
    assert not np.any(q.violated_at(x, net.evaluate(x)))


@pytest.mark.shared
def test_timeout_is_a_verdict():
    net, spec = _instance("AllInOne_30_30.onnx", "prop_30_30.vnnlib")
    res = verify(net, spec, VerifyOptions(timeout_s=0.01, falsify_samples=16, pgd_steps=2))
    assert res.verdict == Verdict.TIMEOUT and res.counterexample is None


def test_confirm_rejects_a_non_violation(tmp_path):
    net, spec = random_case(tmp_path, 4)
    q = spec.queries[0]
    never = Query(q.input_box, (Disjunct(np.zeros((1, 2)), np.zeros((1, 2)), np.array([-1.0])),))
    assert confirm(net, never, q.input_box[:, 0][None]) is None
    always = Query(q.input_box, (Disjunct(np.zeros((1, 2)), np.zeros((1, 2)), np.array([1.0])),))
    x, y = confirm(net, always, q.input_box.mean(axis=1)[None])
    assert np.all(x >= q.input_box[:, 0]) and np.all(x <= q.input_box[:, 1])
    res = verify(net, Spec(2, 2, (always,)), VerifyOptions())
    assert res.verdict == Verdict.VIOLATED and res.stats["found_by"] == "falsifier"


def test_bad_input_is_one_clear_error(tmp_path):
    net, spec = random_case(tmp_path, 5)
    q = spec.queries[0]
    with pytest.raises(InputError, match="3 inputs and 2 outputs, the network 2 and 2"):
        verify(net, Spec(3, 2, spec.queries), VerifyOptions())
    empty = Query(np.array([[1.0, 0.0], [0.0, 1.0]]), q.disjuncts)
    with pytest.raises(InputError, match=r"empty input box \(X_0 in \[1.0, 0.0\]\)"):
        verify(net, Spec(2, 2, (empty,)), VerifyOptions())


def test_cuda_device_without_a_gpu_is_refused_clearly(tmp_path):
    torch = pytest.importorskip("torch")
    if torch.cuda.is_available():
        pytest.skip("a CUDA device is present")
    net, spec = random_case(tmp_path, 6, skip=False)
    with pytest.raises(InputError, match="no CUDA device"):
        verify(net, spec, VerifyOptions(device="cuda"))


def test_cuda_path_refuses_skip_connections(tmp_path, monkeypatch):
    pytest.importorskip("torch")
    from checker import torch_bounds
    monkeypatch.setitem(torch_bounds.DEVICE_MAP, "cuda", "cpu")
    net, spec = random_case(tmp_path, 6, skip=True)
    with pytest.raises(InputError, match="Gemm/Relu chains only"):
        verify(net, spec, VerifyOptions(device="cuda"))


def test_engine_does_not_import_torch_or_onnxruntime_up_front():
    """Per-instance start-up: torch (~1.75 s) never, onnxruntime only to confirm a candidate."""
    import subprocess
    import sys

    code = ("import sys, checker.verify, checker.conformance, checker.milp; "
            "print('torch' in sys.modules, 'onnxruntime' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]
