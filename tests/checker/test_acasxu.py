"""The verifier on the fastest ACAS Xu sample instances (VNN-COMP acasxu_2023): verdicts as
all solvers agreed, the counterexample replayed in onnxruntime. Speed is `make bench`'s job
(perf/bench_acasxu.py), never a test's."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from checker.confirm import run_onnx
from checker.io.onnx_graph import load_network
from checker.io.vnnlib import read_vnnlib
from checker.options import VerifyOptions
from checker.verify import verify
from tests.conftest import SHARED

ACASXU = SHARED / "acasxu_dev"
FAST = [("ACASXU_run2a_4_4_batch_2000.onnx", "prop_2.vnnlib"),
        ("ACASXU_run2a_4_9_batch_2000.onnx", "prop_3.vnnlib"),
        ("ACASXU_run2a_5_4_batch_2000.onnx", "prop_1.vnnlib")]


def _expected() -> dict[tuple[str, str], str]:
    with open(ACASXU / "expected.csv", newline="") as fh:
        return {(r["onnx"], r["vnnlib"]): r["expected"] for r in csv.DictReader(fh)}


@pytest.mark.shared
@pytest.mark.parametrize("onnx_name,prop", FAST)
def test_fast_acasxu_instances_get_the_agreed_verdict(onnx_name, prop):
    if not ACASXU.exists():
        pytest.skip("../shared/acasxu_dev not present")
    net = load_network(str(ACASXU / "onnx" / onnx_name))
    spec = read_vnnlib(str(ACASXU / "vnnlib" / prop))
    res = verify(net, spec, VerifyOptions(timeout_s=116))
    assert res.verdict.value == _expected()[(onnx_name, prop)]
    if res.counterexample is not None:
        x, y = res.counterexample
        y_ort = run_onnx(net, x[None])[0]
        assert np.array_equal(y_ort, y)
        assert any(q.violated_at(x[None], y_ort[None])[0] for q in spec.queries)
