"""VNN-LIB parser: grammar coverage, exact normal form (random formulas), errors with line:col."""
from __future__ import annotations

import gzip

import numpy as np
import pytest

from checker.errors import InputError
from checker.io.vnnlib import check_sizes, parse_vnnlib, read_vnnlib

HEAD = "(declare-const X_0 Real)\n(declare-const X_1 Real)\n(declare-const Y_0 Real)\n"
BOX = "(assert (<= X_0 1))(assert (>= X_0 -1))(assert (<= X_1 2))(assert (>= X_1 0))\n"


def _one(spec):
    """The single query of a spec."""
    assert len(spec.queries) == 1
    return spec.queries[0]


def test_box_and_output_rows():
    q = _one(parse_vnnlib(HEAD + BOX + "(assert (>= Y_0 3.5))"))
    assert np.array_equal(q.input_box, [[-1, 1], [0, 2]])
    (d,) = q.disjuncts
    assert np.array_equal(d.a_x, [[0, 0]]) and np.array_equal(d.a_y, [[-1]])
    assert np.array_equal(d.b, [-3.5])


@pytest.mark.parametrize("text, value", [
    ("1", 1.0), ("-1.5", -1.5), ("1e-3", 1e-3), (".5", 0.5), ("1.0E+2", 100.0), ("+2.", 2.0),
    ("-.25e1", -2.5), ("0.800000011920929", 0.800000011920929),
])
def test_number_notations(text, value):
    q = _one(parse_vnnlib(HEAD + f"(assert (<= X_0 {text}))(assert (>= X_0 -9))"
                          "(assert (<= X_1 1))(assert (>= X_1 0))"))
    assert q.input_box[0, 1] == value


def test_linear_terms_any_order_and_nesting():
    text = HEAD + BOX + """
    ; coefficients before and after, nested products, unary and n-ary minus
    (assert (<= (+ (* 2 X_0) (* X_1 -3) (* 0.5 (* 4 (- Y_0))) (- 7 1 2)) 10))"""
    (d,) = _one(parse_vnnlib(text)).disjuncts
    assert np.array_equal(d.a_x, [[2, -3]]) and np.array_equal(d.a_y, [[-2]])
    assert np.array_equal(d.b, [6])              # 2x0 - 3x1 - 2y0 + 4 <= 10


def test_joint_rows_mix_inputs_and_outputs():
    text = HEAD + BOX + """(assert (or
      (and (<= (- Y_0 (+ (* 13.9 X_0) (* 12.3 X_1) 39.4)) -0.8))
      (and (>= (- Y_0 (+ (* 13.9 X_0) (* 12.3 X_1) 39.4)) 0.7))))"""
    q = _one(parse_vnnlib(text))
    lo, hi = q.disjuncts
    assert np.allclose(lo.a_x, [[-13.9, -12.3]]) and np.array_equal(lo.a_y, [[1]])
    assert np.isclose(lo.b[0], 39.4 - 0.8)
    assert np.allclose(hi.a_x, [[13.9, 12.3]]) and np.array_equal(hi.a_y, [[-1]])
    assert np.isclose(hi.b[0], -39.4 - 0.7)


def test_strict_read_as_non_strict_and_equality():
    q = _one(parse_vnnlib(HEAD + BOX + "(assert (and (< Y_0 1) (> Y_0 -1) (= X_0 Y_0)))"))
    (d,) = q.disjuncts
    # y = 1 violates the strict form, but its closure is what we decide: the superset is sound
    assert d.satisfied(np.array([[1.0, 1.0]]), np.array([[1.0]]))[0]
    assert d.satisfied(np.array([[0.5, 1.0]]), np.array([[0.5]]))[0]
    assert not d.satisfied(np.array([[0.5, 1.0]]), np.array([[0.7]]))[0]     # X_0 != Y_0


def test_disjunctions_of_boxes_become_queries():
    text = HEAD + """(assert (or
        (and (<= X_0 1) (>= X_0 0) (<= X_1 1) (>= X_1 0) (<= Y_0 0))
        (and (<= X_0 3) (>= X_0 2) (<= X_1 1) (>= X_1 0) (<= Y_0 0))
        (and (<= X_0 1) (>= X_0 0) (<= X_1 1) (>= X_1 0) (>= Y_0 5))))"""
    spec = parse_vnnlib(text)
    assert [len(q.disjuncts) for q in spec.queries] == [2, 1]
    assert np.array_equal(spec.queries[1].input_box, [[2, 3], [0, 1]])


def test_scaled_single_variable_bounds_round_outward():
    q = _one(parse_vnnlib(HEAD + "(assert (<= (* 3 X_0) 1))(assert (>= (* 3 X_0) -1))"
                          "(assert (<= (* -1 X_1) 0))(assert (<= X_1 0.1))"))
    assert q.input_box[0, 1] > 1 / 3 and q.input_box[0, 1] == np.nextafter(1 / 3, 1)
    assert q.input_box[0, 0] < -1 / 3
    assert q.input_box[1, 0] == 0 and q.input_box[1, 1] == 0.1     # |c| = 1: exact


def test_whitespace_comments_and_deep_nesting():
    depth = 3000                                   # far past Python's recursion limit
    body = "(and " * depth + "(>= Y_0 1)" + ")" * depth
    text = HEAD.replace(" ", "  \t") + ";comment (assert (<= Y_0 0))\n" + BOX + \
        f"(assert\n  {body} ; trailing\n)"
    (d,) = _one(parse_vnnlib(text)).disjuncts
    assert np.array_equal(d.a_y, [[-1]])


def test_constant_comparisons_drop_or_refute():
    q = _one(parse_vnnlib(HEAD + BOX + "(assert (or (and (<= 3 2) (>= Y_0 1)) (and (<= 1 2) "
                          "(<= Y_0 0))))"))
    (d,) = q.disjuncts
    assert np.array_equal(d.a_y, [[1]])
    with pytest.raises(InputError, match="can never hold"):
        parse_vnnlib(HEAD + BOX + "(assert (<= (* 2 3) 5))")
    with pytest.raises(InputError, match="can never hold"):     # strict, between constants
        parse_vnnlib(HEAD + BOX + "(assert (< 3 3.0))")
    assert parse_vnnlib(HEAD + BOX + "(assert (<= 3 3.0))").queries


def test_no_output_constraint_is_one_empty_disjunct():
    (d,) = _one(parse_vnnlib(HEAD + BOX)).disjuncts
    assert d.a_x.shape == (0, 2) and d.a_y.shape == (0, 1) and d.b.shape == (0,)


def test_gzip(tmp_path):
    p = tmp_path / "p.vnnlib.gz"
    with gzip.open(p, "wt") as fh:
        fh.write(HEAD + BOX + "(assert (>= Y_0 3.5))")
    assert _one(read_vnnlib(str(p))).input_box[1, 1] == 2


def test_vnnlib2_tensor_elements_flatten_in_c_order():
    text = """(vnnlib-version <2.0>)
    (declare-network n (declare-input X Real [2,3]) (declare-output Y Real []))
    """ + "".join(f"(assert (>= X[{i},{j}] {i}))(assert (<= X[{i}, {j}] {10 * i + j}))"
                  for i in range(2) for j in range(3)) + "(assert (== Y X[1,2]))"
    spec = parse_vnnlib(text)
    q = _one(spec)
    assert (spec.n_x, spec.n_y) == (6, 1)
    assert np.array_equal(q.input_box[:, 1], [0, 1, 2, 10, 11, 12])
    (d,) = q.disjuncts
    assert np.array_equal(d.a_x[:, 5], [-1, 1]) and np.array_equal(d.a_y[:, 0], [1, -1])


# --------------------------------------------------------------------------------------------
# Random formulas: the Spec's violation set equals the formula's truth at random points.


def _rand_term(rng, n_x, n_y, depth):
    """(text, evaluator) of a random linear term."""
    kind = rng.integers(0, 5 if depth < 3 else 2)
    if kind == 0:
        c = float(rng.choice([-2.5, -1, 0.5, 3, 1e-1]))
        return (rng.choice([repr(c), f"{c:e}", f"{c:.3E}"]), lambda x, y, c=c: c)
    if kind == 1:
        i = int(rng.integers(0, n_x + n_y))
        name = f"X_{i}" if i < n_x else f"Y_{i - n_x}"
        return name, (lambda x, y, i=i: x[:, i] if i < n_x else y[:, i - n_x])
    parts = [_rand_term(rng, n_x, n_y, depth + 1) for _ in range(int(rng.integers(1, 4)))]
    if kind == 2:
        return ("(+ " + " ".join(p[0] for p in parts) + ")",
                lambda x, y: sum(p[1](x, y) for p in parts))
    if kind == 3:
        if len(parts) == 1:
            return f"(- {parts[0][0]})", lambda x, y: -parts[0][1](x, y)
        return ("(- " + " ".join(p[0] for p in parts) + ")",
                lambda x, y: parts[0][1](x, y) - sum(p[1](x, y) for p in parts[1:]))
    c = float(rng.choice([-2, 0.5, 3]))
    t = parts[0]
    if rng.random() < 0.5:
        return f"(* {c} {t[0]})", lambda x, y: c * t[1](x, y)
    return f"(* {t[0]} {c})", lambda x, y: t[1](x, y) * c


def _rand_formula(rng, n_x, n_y, depth=0):
    """(text, evaluator) of a random and/or formula over linear comparisons."""
    if depth >= 3 or rng.random() < 0.35:
        (ta, fa), (tb, fb) = (_rand_term(rng, n_x, n_y, 1) for _ in range(2))
        op = str(rng.choice(["<=", ">=", "<", ">"]))
        f = {"<=": np.less_equal, "<": np.less, ">=": np.greater_equal, ">": np.greater}[op]
        return f"({op} {ta} {tb})", lambda x, y: f(fa(x, y) + 0 * x[:, 0], fb(x, y))
    kids = [_rand_formula(rng, n_x, n_y, depth + 1) for _ in range(int(rng.integers(1, 4)))]
    op = "and" if rng.random() < 0.5 else "or"
    comb = np.logical_and if op == "and" else np.logical_or
    text = f"({op}\n  " + "\n  ".join(k[0] for k in kids) + ")"

    def ev(x, y):
        out = kids[0][1](x, y)
        for k in kids[1:]:
            out = comb(out, k[1](x, y))
        return out
    return text, ev


@pytest.mark.parametrize("seed", range(40))
def test_random_formulas_match_direct_evaluation(seed):
    rng = np.random.default_rng(seed)
    n_x, n_y = int(rng.integers(1, 4)), int(rng.integers(1, 3))
    lo = rng.uniform(-2, 0, n_x)
    hi = lo + rng.uniform(0.5, 2, n_x)
    head = "".join(f"(declare-const X_{i} Real)\n" for i in range(n_x))
    head += "".join(f"(declare-const Y_{j} Real)\n" for j in range(n_y))
    head += "".join(f"(assert (>= X_{i} {float(lo[i])!r}))\n(assert (<= X_{i} {float(hi[i])!r}))\n"
                    for i in range(n_x))
    parts = [_rand_formula(rng, n_x, n_y) for _ in range(int(rng.integers(1, 3)))]
    text = head + "".join(f"(assert {t})\n" for t, _ in parts)
    try:
        spec = parse_vnnlib(text)
    except InputError as exc:                     # only legitimate refusals
        assert "can never hold" in str(exc) or "empty input box" in str(exc)
        return
    x = rng.uniform(lo - 0.5, hi + 0.5, (4000, n_x))
    y = rng.uniform(-6, 6, (4000, n_y))
    truth = np.all((x >= lo) & (x <= hi), axis=1)
    for _, ev in parts:
        truth &= ev(x, y)
    got = np.zeros(len(x), dtype=bool)
    for q in spec.queries:
        got |= q.violated_at(x, y)
    # random points hit an equality boundary with probability 0; the rest must agree exactly
    assert np.array_equal(got, truth)


# --------------------------------------------------------------------------------------------
# Errors: one line, the place, a fix


@pytest.mark.parametrize("body, where, message", [
    ("(assert (<= X_0 1)", "5:1", "never closed"),
    ("(assert (<= X_0 1)))", "5:20", "unmatched"),
    ("(assert (<= (* X_0 X_1) 1))", "5:13", "non-linear"),
    ("(assert (<= (* X_0 (+ X_1 2.0)) 25.0))", "5:13", "non-linear"),
    ("(assert (<= Z_0 1))", "5:13", "not a declared variable"),
    ("(assert (<= Y_1 1))", "5:13", "not a declared variable"),
    ("(assert (<= X_0))", "5:9", "has 1 argument"),
    ("(assert (<= X_0 1 2))", "5:9", "has 3 arguments"),
    ("(assert (<= (0.7 (- Y_0 X_0))))", "5:9", "has 1 argument"),
    ("(assert (<= (1 X_0) 2))", "5:13", "must start with an operator"),
    ("(assert (!= X_0 1))", "5:9", "not supported"),
    ("(assert (not (<= X_0 1)))", "5:9", "not part of VNN-LIB"),
    ("(assert (<= (/ X_0 2) 1))", "5:13", "division"),
    ("(assert (and))", "5:9", "empty (and)"),
    ("(assert X_0)", "5:9", "where a formula is expected"),
    ("(assert (+ X_0 1))", "5:9", "arithmetic term where a formula"),
    ("(assert (<= X_0 1e999))", "5:17", "float64 range"),
    ("(assert (<= X_0 1) (<= X_0 2))", "5:1", "one formula"),
    ("(check-sat)", "5:1", "not supported as a top-level"),
    ("(assert (<= X_0 1)) junk", "5:21", "stray token"),
    ("(assert (<= X_0 \"a))", "5:17", "unterminated string"),
])
def test_errors_name_line_and_column(body, where, message):
    text = HEAD + "(declare-const X_2 Real)\n" + body
    with pytest.raises(InputError) as err:
        parse_vnnlib(text, "prop.vnnlib")
    line = err.value.one_line()
    assert line.startswith(f"prop.vnnlib:{where}: ") and message in line, line
    assert "(fix: " in line and "\n" not in line


@pytest.mark.parametrize("text, message", [
    ("(declare-const X_0 Real)(declare-const X_0 Real)", "declared twice"),
    ("(declare-const X_0 Real)(declare-const X_2 Real)", "X_2 declared but X_1 is not"),
    ("(declare-const X_0 Int)", "type 'Int'"),
    ("(declare-const A Real)", "neither X_i nor Y_i"),
    ("(declare-const Y_0 Real)(assert (<= Y_0 1))", "no input variables"),
    (HEAD + "(assert (<= X_0 1))(assert (<= X_1 1))(assert (>= X_1 0))", "X_0 has no lower"),
    (HEAD + BOX + "(assert (>= X_0 1.5))", "empty input box: X_0 >= 1.5"),
    (HEAD + "(assert (or " + "(or (>= Y_0 1) (<= Y_0 0))" * 1 + "))" +
     "(assert (and " + "(or (>= Y_0 1) (<= Y_0 0))" * 20 + "))", "more than 100000 disjuncts"),
])
def test_declaration_and_box_errors(text, message):
    with pytest.raises(InputError, match=message.replace("(", r"\(")):
        parse_vnnlib(text, "p.vnnlib")


def test_missing_and_unreadable_files(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_vnnlib(str(tmp_path / "nope.vnnlib"))
    bad = tmp_path / "bad.vnnlib.gz"
    bad.write_bytes(b"not gzip at all")
    with pytest.raises(InputError, match="cannot read"):
        read_vnnlib(str(bad))


def test_check_sizes_names_both_counts():
    spec = parse_vnnlib(HEAD + BOX)
    check_sizes(spec, 2, 1, "p.vnnlib", "net.onnx")
    with pytest.raises(InputError, match=r"declares 2 inputs \(X_0..X_1\) but the network "
                       r"net.onnx has 4"):
        check_sizes(spec, 4, 1, "p.vnnlib", "dir/net.onnx")
    with pytest.raises(InputError, match="declares 1 output "):
        check_sizes(spec, 2, 2, "p.vnnlib", "net.onnx")
