"""VNN-LIB parser on the shared files: the 2024 benchmark, its malformed *_io files, VNN-LIB 2.0."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from checker.errors import InputError
from checker.io.vnnlib import parse_vnnlib, read_vnnlib
from tests.conftest import LINEARIZENN, SHARED

VNNLIB2 = SHARED / "vnnlib2" / "test"
pytestmark = pytest.mark.shared


def _need(path):
    if not path.exists():
        pytest.skip(f"{path} not present")


def test_every_linearizenn_property_parses():
    _need(LINEARIZENN)
    with open(LINEARIZENN / "instances.csv") as fh:
        rows = list(csv.reader(fh))
    assert len(rows) == 60
    for _, prop, _ in rows:
        spec = read_vnnlib(str(LINEARIZENN / prop))
        (q,) = spec.queries
        assert (spec.n_x, spec.n_y) == (4, 2) and len(q.disjuncts) == 2
        assert np.all(q.input_box[:, 0] < q.input_box[:, 1])
        # both disjuncts are single output bounds: Y_0 >= c or Y_1 >= c'
        for d, j in zip(q.disjuncts, (0, 1)):
            assert not d.a_x.any() and d.a_y[0, j] == -1 and d.a_y[0, 1 - j] == 0


def test_authors_io_files_are_rejected_as_malformed():
    _need(LINEARIZENN)
    files = sorted((LINEARIZENN / "vnnlib").glob("*_io.vnnlib"))
    assert len(files) == 60
    for f in files:
        with pytest.raises(InputError) as err:
            read_vnnlib(str(f))
        line = err.value.one_line()
        assert line.startswith(f"{f}:") and "malformed comparison" in line
        assert "has 1 argument" in line and "_io.vnnlib files are known" in line


def test_linearizenn_box_is_read_exactly():
    _need(LINEARIZENN)
    (q,) = read_vnnlib(str(LINEARIZENN / "vnnlib" / "prop_10_10.vnnlib")).queries
    assert q.input_box[2, 0] == -1.3253693580627441 and q.input_box[2, 1] == -1.3008254766464233
    assert q.disjuncts[0].b[0] == -40.20435333251953


@pytest.mark.parametrize("name, n_x, n_y, n_disjuncts", [
    ("acc.vnnlib", 3, 1, 2), ("cartpole.vnnlib", 4, 2, 1), ("drones.vnnlib", 12, 1, 2),
    ("dubinsrejoin.vnnlib", 8, 8, 1), ("lunarlander.vnnlib", 8, 4, 1),
    ("single_network.vnnlib", 3, 4, 8),
])
def test_vnnlib2_single_network_files_parse(name, n_x, n_y, n_disjuncts):
    _need(VNNLIB2)
    spec = read_vnnlib(str(VNNLIB2 / name))
    assert (spec.n_x, spec.n_y) == (n_x, n_y)
    assert sum(len(q.disjuncts) for q in spec.queries) == n_disjuncts


def test_acc_keeps_the_non_box_input_constraint_as_a_row():
    _need(VNNLIB2)
    (q,) = read_vnnlib(str(VNNLIB2 / "acc.vnnlib")).queries
    assert np.array_equal(q.input_box, [[0, 50], [-50, 50], [0, 150]])
    for d in q.disjuncts:                 # -1.5 X[1] + X[2] <= -15 is in every disjunct
        assert any(np.array_equal(r, [0, -1.5, 1]) and b == -15 for r, b in zip(d.a_x, d.b))


@pytest.mark.parametrize("name, where, message", [
    ("initialized.vnnlib", "4:28", "initialized inputs (VNN-LIB 2.1) are unsupported"),
    ("intermediate_nodes.vnnlib", "4:2", "declare-hidden) are unsupported"),
    ("multiple_networks.vnnlib", "7:1", "3 networks declared; exactly one is supported"),
    ("mnist.vnnlib", None, "X[0,1] has no lower bound"),     # the file elides its bounds ('; ...')
])
def test_vnnlib2_unsupported_or_incomplete_files_are_refused(name, where, message):
    _need(VNNLIB2)
    path = VNNLIB2 / name
    with pytest.raises(InputError) as err:
        read_vnnlib(str(path))
    line = err.value.one_line()
    assert line.startswith(f"{path}:{where}: " if where else f"{path}: ") and message in line


def _linearise_cases():
    """(assert ...) statements of test_linearise.vnnlib with their 'Expected' comments."""
    text = (VNNLIB2 / "test_linearise.vnnlib").read_text()
    lines = text.splitlines()
    return [(lines[k - 1], line) for k, line in enumerate(lines)
            if line.startswith("(assert") and "Expected LHS" in lines[k - 1]]


def test_vnnlib2_linearise_cases_give_the_expected_rows():
    _need(VNNLIB2)
    head = ("(vnnlib-version <2.0>)(declare-network t (declare-input X Real [3])"
            "(declare-output Y Real []))" + "".join(f"(assert (>= X[{i}] -9))(assert (<= X[{i}] 9))"
                                                   for i in range(3)))
    # (coefficients of X, constant) of LHS <= or >= RHS, transcribed from the file's comments
    expected = [((1, 0, 0), 5), ((-1, 0, 0), 0), ((1, 0, 0), -5), ((-1, 0, 0), 5), ((3.5, 0, 0), 0),
                ((-2, 0, 0), 0), ((2, 0, 0), 5), ((0, 0, 0), 0), ((1, -1, 0), 3), ((1, -1, -1), 0),
                ((-1, -1, 0), 5), ((0, 0, 0), 0), ((1, 0, 0), 0), ((1, 0, 0), 0), ((0, 0, 0), 15),
                ((0, 0, 0), 8), ((-1, 1, 0), 3), ((6, 0, 0), 2), ((-1, -1, 1), 10)]
    cases = _linearise_cases()
    assert len(cases) == len(expected)
    rng = np.random.default_rng(0)
    x = rng.uniform(-9, 9, (500, 3))
    y = np.zeros((500, 1))
    for (comment, stmt), (coef, const) in zip(cases, expected):
        spec = parse_vnnlib(head + stmt, "test_linearise.vnnlib")
        lhs = x @ np.array(coef, dtype=float) + const
        rhs = float(stmt.rsplit(" ", 1)[1].rstrip(")"))
        truth = lhs >= rhs if stmt.startswith("(assert (>=") else lhs <= rhs
        got = np.zeros(500, dtype=bool)
        for q in spec.queries:
            got |= q.violated_at(x, y)
        assert np.array_equal(got, truth), comment


def test_vnnlib2_nonlinear_cases_are_refused():
    _need(VNNLIB2)
    head = ("(vnnlib-version <2.0>)(declare-network t (declare-input X Real [3])"
            "(declare-output Y Real []))\n")
    for stmt in ("(assert (<= (* X[0] X[1]) 10.0))", "(assert (<= (* X[0] (+ X[1] 2.0)) 25.0))"):
        with pytest.raises(InputError, match=r"t.vnnlib:2:13: non-linear"):
            parse_vnnlib(head + stmt, "t.vnnlib")
