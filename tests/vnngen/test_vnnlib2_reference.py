"""vnngen's VNN-LIB 2.0 files through the reference parser (vnnlib 1.0.2, what the competition's
scorer reads 2.0 with), and against this project's own reader: two readers, one truth.

* the ``2.0/`` twins the shipped generator draws: the reference parser reads each, and its
  property is the one our reader makes of the same file and of the ``1.0/`` twin, exactly;
* the io form (a property mixing inputs and outputs in one linear term, written in VNN-LIB 1.0):
  each exported file, restated in 2.0 syntax, reads through the reference parser's linearisation
  to the same violation set as our 1.0 reader gives on random points.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from checker.io.vnnlib import parse_vnnlib_own, read_vnnlib
from checker.io.vnnlib2 import parse_vnnlib2, read_vnnlib2
from tests.vnngen.test_reader_conventions import _generate, _small_copy, models12  # noqa: F401
from vnngen.cli import main as vnngen_main


def _same_spec(a, b) -> None:
    """Equal boxes and equal rows, query by query and disjunct by disjunct."""
    assert (a.n_x, a.n_y, len(a.queries)) == (b.n_x, b.n_y, len(b.queries))
    for qa, qb in zip(a.queries, b.queries):
        assert np.array_equal(qa.input_box, qb.input_box)
        assert len(qa.disjuncts) == len(qb.disjuncts)
        for da, db in zip(qa.disjuncts, qb.disjuncts):
            for f in ("a_x", "a_y", "b"):
                assert np.array_equal(getattr(da, f), getattr(db, f)), f


def _violated(spec, x, y) -> np.ndarray:
    got = np.zeros(len(x), dtype=bool)
    for q in spec.queries:
        got |= q.violated_at(x, y)
    return got


def test_generated_2_0_twins_pass_the_reference_parser_and_match_both_readers(tmp_path):
    folder = _small_copy(tmp_path)
    files = _generate(folder, 0)
    twins = sorted(k for k in files if k.startswith("2.0/vnnlib/"))
    assert len(twins) == 4
    for rel in twins:
        path = folder / rel
        text = path.read_text()
        assert "X real [" in text and "Y real [2]" in text
        q = read_vnnlib2(str(path))                        # the reference parser
        assert [n.name for n in q.networks] == ["N"]
        assert (q.networks[0].inputs[0].element_type, q.networks[0].outputs[0].shape) == \
            ("real", (2,))
        _same_spec(q.spec, parse_vnnlib_own(text, str(path)))               # our 2.0 reader
        _same_spec(q.spec, read_vnnlib(str(folder / rel.replace("2.0/", "1.0/", 1))))   # 1.0 twin
        rng = np.random.default_rng(1)                      # and a non-trivial property at that
        (query,) = q.spec.queries
        x = rng.uniform(query.input_box[:, 0], query.input_box[:, 1], (200, q.spec.n_x))
        thresholds = [-d.b[0] for d in query.disjuncts]     # Y_0 >= c0 or Y_1 >= c1
        y = np.array(thresholds)[None, :] + rng.uniform(-1, 1, (200, 2))
        hit = _violated(q.spec, x, y)
        assert 0 < hit.sum() < 200
        assert np.array_equal(hit, (y[:, 0] >= thresholds[0]) | (y[:, 1] >= thresholds[1]))


def test_generated_2_0_twins_through_the_2_0_command_line(tmp_path, capsys):
    """`checker verify TWIN --network N=FILE` answers as the 1.0 twin does; every sat's
    assignment replays through onnxruntime within the scorer's 1e-4."""
    import onnxruntime as ort
    from checker.cli import main
    from checker.io.assignment import read_assignment
    folder = _small_copy(tmp_path)
    _generate(folder, 0)
    rows = [r.split(",") for r in (folder / "2.0" / "instances.csv").read_text().splitlines()]
    verdicts = []
    for onnx_rel, prop_rel, _ in rows:
        twin = folder / "2.0" / prop_rel
        assert main(["verify", str(twin), "--network", f"N={folder / '2.0' / onnx_rel}",
                     "--timeout", "60"]) == 0
        lines = capsys.readouterr().out.splitlines()
        assert main(["verify", str(folder / "1.0" / onnx_rel), str(folder / "1.0" / prop_rel),
                     "--timeout", "60"]) == 0
        assert capsys.readouterr().out.strip() == lines[0]
        verdicts.append(lines[0])
        if lines[0] != "sat":
            assert lines == ["unsat"]
            continue
        got = read_assignment("\n".join(lines[1:]))
        spec = read_vnnlib2(str(twin)).spec
        assert list(got) == ["X", "Y"] and got["X"][:2] == ("real", (spec.n_x,))
        sess = ort.InferenceSession(str(folder / "2.0" / onnx_rel),
                                    providers=["CPUExecutionProvider"])
        inp = sess.get_inputs()[0]
        x = got["X"][2]
        y = np.asarray(sess.run(None, {inp.name: x.astype(np.float32).reshape(1, -1)})[0],
                       dtype=np.float64).ravel()
        assert np.allclose(y, got["Y"][2], atol=1e-4, rtol=0)
        assert _violated_tol(spec, x[None], y[None], 1e-4)[0]
    assert sorted(verdicts) == ["sat", "sat", "unsat", "unsat"]    # the draw: 2 sat, 2 unsat


def _violated_tol(spec, x, y, tol):
    got = np.zeros(len(x), dtype=bool)
    for q in spec.queries:
        got |= q.violated_at(x, y, tol=tol)
    return got


def _as_2_0(text: str, n_x: int, n_y: int) -> str:
    """A VNN-LIB 1.0 file restated in 2.0 syntax: X_i -> X[i], Y_j -> Y[j], one network."""
    body = "\n".join(ln for ln in text.splitlines() if not ln.startswith("(declare-const"))
    body = re.sub(r"\b([XY])_(\d+)\b", r"\1[\2]", body)
    head = (f"(vnnlib-version <2.0>)\n(declare-network N\n    (declare-input X real [{n_x}])\n"
            f"    (declare-output Y real [{n_y}])\n)\n")
    return head + body


def test_io_form_exports_read_the_same_through_the_reference_parser(tmp_path, tiny_net,
                                                                    models12):  # noqa: F811
    out = tmp_path / "io"
    assert vnngen_main(["export", "--models", str(models12), "--form", "io", "--network",
                        str(tiny_net), "--out", str(out), "--no-progress"]) == 0
    props = sorted((out / "vnnlib").iterdir())
    assert len(props) == 4
    rng = np.random.default_rng(0)
    for path in props:
        text = path.read_text()
        own = read_vnnlib(str(path))                        # VNN-LIB 1.0: our reader
        assert own.queries[0].disjuncts[0].a_x.any()        # the io form: X inside the rows
        ref = parse_vnnlib2(_as_2_0(text, own.n_x, own.n_y), path.name).spec
        assert np.array_equal(ref.queries[0].input_box, own.queries[0].input_box)
        box = own.queries[0].input_box
        x = rng.uniform(box[:, 0], box[:, 1], (4000, own.n_x))
        d = own.queries[0].disjuncts[0]                     # y around the first threshold
        centre = (d.b[0] - x @ d.a_x[0]) / d.a_y[0, 0]
        y = (centre + rng.uniform(-0.05, 0.05, 4000))[:, None]
        hit = _violated(own, x, y)
        assert 0 < hit.sum() < 4000
        assert np.array_equal(hit, _violated(ref, x, y)), path.name


def test_the_shipped_generator_writes_the_lowercase_real_type():
    src = (Path(__file__).resolve().parents[2] / "benchmarks" / "vnncomp_taxinet_default"
           / "generate_properties.py").read_text()
    assert "(declare-input X real [" in src and "Real [" not in src
