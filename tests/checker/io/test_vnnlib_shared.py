"""VNN-LIB parser on the shared files: the 2024 benchmark, its malformed *_io files, VNN-LIB 2.0."""
from __future__ import annotations

import csv

import numpy as np
import pytest

from checker.errors import InputError
from checker.io.vnnlib import parse_vnnlib, parse_vnnlib_own, read_vnnlib
from checker.io.vnnlib2 import Unsupported, parse_vnnlib2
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


# VNN-LIB 2.0: the standard's syntax tests. vnnlib 1.0.2 (the reference parser, what reads 2.0
# files here) types the spelling 'Real' of these files as Unknown, which no constant matches, so a
# file multiplying a 'Real' tensor by a constant is refused, as the competition would refuse it.
# The same files respelled 'real' are read by both readers, which must agree on random points.

def _respelled(name: str) -> str:
    return (VNNLIB2 / name).read_text().replace(" Real ", " real ")


@pytest.mark.parametrize("name, n_x, n_y, n_disjuncts", [
    ("cartpole.vnnlib", 4, 2, 1), ("drones.vnnlib", 12, 1, 2), ("dubinsrejoin.vnnlib", 8, 8, 1),
    ("lunarlander.vnnlib", 8, 4, 1),
])
def test_vnnlib2_files_the_reference_parser_accepts_are_read(name, n_x, n_y, n_disjuncts):
    _need(VNNLIB2)
    spec = read_vnnlib(str(VNNLIB2 / name))
    assert (spec.n_x, spec.n_y) == (n_x, n_y)
    assert sum(len(q.disjuncts) for q in spec.queries) == n_disjuncts


@pytest.mark.parametrize("name, where, message", [
    ("acc.vnnlib", "8", "Type mismatch in arithmetic expression: 'X' (and 4 more)"),
    ("single_network.vnnlib", "7", "Type mismatch in arithmetic expression"),
    ("test_linearise.vnnlib", "23", "Type mismatch in arithmetic expression"),
    ("initialized.vnnlib", "4:28", "syntax error at 'initialized'"),
    ("intermediate_nodes.vnnlib", "8", "Type mismatch"),
    ("mnist.vnnlib", None, "X[0,1] has no lower bound"),     # the file elides its bounds ('; ...')
    ("multiple_networks.vnnlib", None, "A[1] has no lower bound"),   # bounds only some elements
])
def test_vnnlib2_files_the_reference_parser_refuses_are_one_line_errors(name, where, message):
    _need(VNNLIB2)
    path = VNNLIB2 / name
    with pytest.raises(InputError) as err:
        read_vnnlib(str(path))
    line = err.value.one_line()
    assert line.startswith(f"{path}:{where}: " if where else f"{path}: ") and message in line
    assert "\n" not in line
    if "Type mismatch" in message:
        assert "as real (lowercase)" in line


def _agree(text: str, name: str, n: int = 4000) -> None:
    """Both readers give the same violation set on random points in and around the box."""
    ref, own = parse_vnnlib2(text, name).spec, parse_vnnlib_own(text, name)
    assert (ref.n_x, ref.n_y) == (own.n_x, own.n_y)
    box = ref.queries[0].input_box
    rng = np.random.default_rng(0)
    width = box[:, 1] - box[:, 0] + 1e-3
    x = rng.uniform(box[:, 0], box[:, 1], (n, ref.n_x))              # inside
    k = n // 4                                                        # corners: where roundings
    x[:k] = np.where(rng.random((k, ref.n_x)) < 0.5, box[:, 0], box[:, 1])   # would differ
    x[k:2 * k] += rng.choice([-1.0, 0.0, 1.0], (k, ref.n_x)) * 0.05 * width   # near the faces
    scale = 1.0 + max(float(np.abs(d.b).max(initial=0.0)) for q in ref.queries
                      for d in q.disjuncts)
    y = rng.uniform(-2 * scale, 2 * scale, (n, ref.n_y))
    hits = []
    for spec in (ref, own):
        got = np.zeros(n, dtype=bool)
        for q in spec.queries:
            got |= q.violated_at(x, y)
        hits.append(got)
    assert np.array_equal(*hits), name
    assert 0 < hits[0].sum() < n, name            # the comparison saw both sides


@pytest.mark.parametrize("name", ["acc.vnnlib", "cartpole.vnnlib", "drones.vnnlib",
                                  "dubinsrejoin.vnnlib", "lunarlander.vnnlib",
                                  "single_network.vnnlib"])
def test_vnnlib2_both_readers_agree_on_the_respelled_syntax_tests(name):
    _need(VNNLIB2)
    _agree(_respelled(name), name)


def test_acc_keeps_the_non_box_input_constraint_as_a_row():
    _need(VNNLIB2)
    (q,) = parse_vnnlib(_respelled("acc.vnnlib"), "acc.vnnlib").queries
    assert np.array_equal(q.input_box, [[0, 50], [-50, 50], [0, 150]])
    for d in q.disjuncts:                 # -1.5 X[1] + X[2] <= -15 is in every disjunct
        assert any(np.array_equal(r, [0, -1.5, 1]) and b == -15 for r, b in zip(d.a_x, d.b))


def test_vnnlib2_hidden_nodes_are_read_by_the_reference_parser_only():
    _need(VNNLIB2)
    text = _respelled("intermediate_nodes.vnnlib")
    q = parse_vnnlib2(text, "n.vnnlib")
    (net,) = q.networks
    assert [t.name for t in net.hidden] == ["N"] and q.needs_product()
    with pytest.raises(InputError, match=r"declare-hidden\) are unsupported"):
        parse_vnnlib_own(text, "n.vnnlib")


def _linearise_cases():
    """(assert ...) statements of test_linearise.vnnlib with their 'Expected' comments."""
    text = (VNNLIB2 / "test_linearise.vnnlib").read_text()
    lines = text.splitlines()
    return [(lines[k - 1], line) for k, line in enumerate(lines)
            if line.startswith("(assert") and "Expected LHS" in lines[k - 1]]


_HEAD = ("(vnnlib-version <2.0>)(declare-network t (declare-input X real [3])"
         "(declare-output Y real []))" + "".join(f"(assert (>= X[{i}] -9.0))(assert (<= X[{i}] 9.0))"
                                                for i in range(3)))


def test_vnnlib2_linearise_cases_give_the_expected_rows():
    _need(VNNLIB2)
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
        lhs = x @ np.array(coef, dtype=float) + const
        rhs = float(stmt.rsplit(" ", 1)[1].rstrip(")"))
        truth = lhs >= rhs if stmt.startswith("(assert (>=") else lhs <= rhs
        for reader in (parse_vnnlib, parse_vnnlib_own):      # the reference parser, then ours
            spec = reader(_HEAD + stmt, "test_linearise.vnnlib")
            got = np.zeros(500, dtype=bool)
            for q in spec.queries:
                got |= q.violated_at(x, y)
            assert np.array_equal(got, truth), (reader.__name__, comment)


def test_vnnlib2_nonlinear_cases_are_refused():
    _need(VNNLIB2)
    for stmt in ("(assert (<= (* X[0] X[1]) 10.0))", "(assert (<= (* X[0] (+ X[1] 2.0)) 25.0))"):
        with pytest.raises(Unsupported, match=r"^t.vnnlib:2: Non-linear expression"):
            parse_vnnlib(_HEAD + "\n" + stmt, "t.vnnlib")
        with pytest.raises(InputError, match=r"t.vnnlib:2:\d+: non-linear"):
            parse_vnnlib_own(_HEAD + "\n" + stmt, "t.vnnlib")
