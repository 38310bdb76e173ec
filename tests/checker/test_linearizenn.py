"""The 2024 VNN-COMP linearizenn benchmark: every instance right (1 sat, 59 unsat).

Each ``sat`` counterexample is re-checked here with a fresh onnxruntime session on the original
file, independently of the checker's own confirmation. The default tier runs one instance per
grid size class plus the sat one; the ``slow`` tier runs all 60 in one process.
"""
from __future__ import annotations

import csv

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from checker.io.vnnlib import read_vnnlib
from checker.options import VerifyOptions
from checker.spec import Verdict
from checker.verify import verify
from tests.conftest import LINEARIZENN

pytestmark = pytest.mark.shared


def _rows():
    path = LINEARIZENN / "expected_results.csv"
    if not path.exists():
        return []
    with open(path, newline="") as fh:
        return [(r["onnx"], r["vnnlib"], r["expected"]) for r in csv.DictReader(fh)]


ROWS = _rows()
# the sat instance, and unsat ones on a small, a medium and a large grid's network
SUBSET = [r for r in ROWS if r[1] in ("prop_10_10.vnnlib", "prop_10_10_4.vnnlib",
                                      "prop_30_30_1.vnnlib", "prop_120_30_4.vnnlib")]
_NETS: dict[str, object] = {}


def _onnxruntime(path, x):
    import onnxruntime as ort
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    shape = [d if isinstance(d, int) and d > 0 else 1 for d in inp.shape]
    return np.asarray(sess.run(None, {inp.name: np.asarray(x, np.float32).reshape(shape)})[0],
                      dtype=np.float64).ravel()


def _check(onnx_name, vnnlib_name, expected):
    onnx_path = LINEARIZENN / "onnx" / onnx_name
    if onnx_name not in _NETS:
        _NETS[onnx_name] = load_network(str(onnx_path))
    spec = read_vnnlib(str(LINEARIZENN / "vnnlib" / vnnlib_name))
    res = verify(_NETS[onnx_name], spec, VerifyOptions(timeout_s=300))
    assert res.verdict.value == expected, (vnnlib_name, res.verdict, res.stats)
    if res.verdict is Verdict.VIOLATED:
        x, y = (np.asarray(v, dtype=np.float64) for v in res.counterexample)
        assert np.array_equal(x.astype(np.float32).astype(np.float64), x)   # a float32 input
        y_ort = _onnxruntime(onnx_path, x)
        assert np.array_equal(y, y_ort)
        assert any(q.violated_at(x[None], y_ort[None])[0] for q in spec.queries)


@pytest.mark.parametrize("onnx_name, vnnlib_name, expected", SUBSET,
                         ids=[r[1] for r in SUBSET])
def test_representative_instances(onnx_name, vnnlib_name, expected):
    if not ROWS:
        pytest.skip("linearizenn not present")
    _check(onnx_name, vnnlib_name, expected)


@pytest.mark.slow
def test_all_sixty_instances():
    if not ROWS:
        pytest.skip("linearizenn not present")
    assert len(ROWS) == 60 and sum(r[2] == "sat" for r in ROWS) == 1
    for row in ROWS:
        _check(*row)
