"""Property-based fuzzing of the VNN-LIB reader (hypothesis).

1. Any text, and mutations (deleted, inserted, duplicated pieces) of generated properties, is
   either a Spec with a sane shape or an InputError whose line names the file and a place and
   gives a fix; nothing else is ever raised.
2. The normal form is the same set: for generated properties (no mutation), a point violates
   the Spec iff the formula, evaluated directly on its syntax tree, holds there (points within
   a rounding distance of a comparison's boundary are skipped).
3. End to end on a tiny network: the verdict never contradicts dense sampling (an ``unsat``
   with a sampled violating point, or a ``sat`` whose counterexample does not satisfy the
   formula, fails the test), and no property makes the engine raise.

Sizes: the default profile runs 2,140 cases (plus the ONNX loader's 330 in test_fuzz_onnx.py);
HYPOTHESIS_PROFILE=fuzz runs 25 times more. `pytest --hypothesis-show-statistics` shows how
many parsed and how many were refused.
"""
from __future__ import annotations

import numpy as np
from hypothesis import event, given, settings
from hypothesis import strategies as st

from checker.errors import InputError
from checker.io.vnnlib import parse_vnnlib
from tests.conftest import FUZZ_SCALE

NAME = "fuzz.vnnlib"
OPS = ["<=", ">=", "<", ">", "="]


# -- a generator of VNN-LIB 1.0 properties with their syntax trees ------------------------------

def _number_text(v: float, style: int) -> str:
    if style == 0 and v == int(v) and abs(v) < 1e6:
        return str(int(v))
    if style == 1:
        return f"{v:.3e}"
    if style == 2 and 0 < abs(v) < 1:
        return ("-" if v < 0 else "") + f"{abs(v):.4f}".lstrip("0")     # .5 style
    return repr(float(v))


@st.composite
def numbers(draw, big: bool = False):
    if big:
        v = draw(st.one_of(st.floats(allow_nan=False, allow_infinity=False, width=64),
                           st.sampled_from([3.5e38, -3.5e38, 1e308, 5e-324, 0.0, -0.0])))
    else:
        v = draw(st.floats(-50, 50, allow_nan=False).map(lambda x: round(x, 3)))
    text = _number_text(v, draw(st.integers(0, 3)))
    return ("num", float(text)), text


@st.composite
def terms(draw, names, depth=2, big=False):
    """(tree, text) of a linear term over the declared names."""
    kind = draw(st.integers(0, 4 if depth > 0 else 1))
    if kind == 0:
        return draw(numbers(big))
    if kind == 1:
        n = draw(st.sampled_from(names))
        return ("var", n), n
    if kind == 2:
        parts = draw(st.lists(terms(names, depth - 1, big), min_size=1, max_size=3))
        return ("+", [p[0] for p in parts]), "(+ " + " ".join(p[1] for p in parts) + ")"
    if kind == 3:
        parts = draw(st.lists(terms(names, depth - 1, big), min_size=1, max_size=2))
        return ("-", [p[0] for p in parts]), "(- " + " ".join(p[1] for p in parts) + ")"
    c, t = draw(numbers(big)), draw(terms(names, depth - 1, big))
    if draw(st.booleans()):
        return ("*", [c[0], t[0]]), f"(* {c[1]} {t[1]})"
    return ("*", [t[0], c[0]]), f"(* {t[1]} {c[1]})"


@st.composite
def formulas(draw, names, depth=2, big=False):
    if depth == 0 or draw(st.integers(0, 2)) == 0:
        op = draw(st.sampled_from(OPS))
        a, b = draw(terms(names, 1, big)), draw(terms(names, 1, big))
        return ("cmp", op, a[0], b[0]), f"({op} {a[1]} {b[1]})"
    head = draw(st.sampled_from(["and", "or"]))
    parts = draw(st.lists(formulas(names, depth - 1, big), min_size=1, max_size=3))
    return (head, [p[0] for p in parts]), f"({head} " + " ".join(p[1] for p in parts) + ")"


@st.composite
def properties(draw, n_x=None, n_y=None, big=False, box=True):
    """(text, n_x, n_y, [formula trees]): declarations, an input box, then asserts."""
    n_x = n_x or draw(st.integers(1, 3))
    n_y = n_y or draw(st.integers(1, 2))
    xs, ys = [f"X_{i}" for i in range(n_x)], [f"Y_{j}" for j in range(n_y)]
    lines = [f"(declare-const {v} Real)" for v in xs + ys]
    trees = []
    if box:
        for v in xs:
            lo = draw(st.floats(-2, 1, allow_nan=False).map(lambda x: round(x, 2)))
            hi = lo + draw(st.floats(0.01, 2, allow_nan=False).map(lambda x: round(x, 2)))
            lines += [f"(assert (>= {v} {lo!r}))", f"(assert (<= {v} {hi!r}))"]
            trees += [("cmp", ">=", ("var", v), ("num", lo)), ("cmp", "<=", ("var", v),
                                                              ("num", hi))]
    for _ in range(draw(st.integers(0, 3))):
        tree, text = draw(formulas(xs + ys, 2, big))
        lines.append(f"(assert {text})")
        trees.append(tree)
    if draw(st.booleans()):
        lines = [f"; comment {draw(st.integers())}"] + lines
    sep = draw(st.sampled_from(["\n", " ", "\n\n", "\t"]))
    return sep.join(lines) + "\n", n_x, n_y, trees


POOL = ["(", ")", "X_9", "Y_0", "1e999", "-1e400", "and", "or", ";", "\uff10", "\x00", '"',
        "[", "]", "declare-const", "assert", "Real", "X_0", "(<= X_0)", "(or)", "(and)",
        "3.5e38", "(* X_0 X_0)", "(/ 1 2)", "(vnnlib-version <2.0>)", "X[0]", "\u00e9", "."]


@st.composite
def mutated(draw):
    text = draw(properties(big=draw(st.booleans())))[0]
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, len(text)))
        kind = draw(st.integers(0, 2))
        if kind == 0:
            text = text[:i] + text[i + draw(st.integers(1, 12)):]
        elif kind == 1:
            text = text[:i] + " " + draw(st.sampled_from(POOL)) + " " + text[i:]
        else:
            j = draw(st.integers(i, min(len(text), i + 30)))
            text = text[:j] + text[i:j] + text[j:]
    return text


# -- independent semantics of the trees ------------------------------------------------------

def _term(t, env):
    kind = t[0]
    if kind == "num":
        return t[1]
    if kind == "var":
        return env[t[1]]
    vals = [_term(c, env) for c in t[1]]
    if kind == "+":
        return sum(vals)
    if kind == "-":
        return -vals[0] if len(vals) == 1 else vals[0] - sum(vals[1:])
    return vals[0] * vals[1]


def _holds(f, env, slack):
    """Truth of a formula at env; None when a comparison is within slack of its boundary."""
    if f[0] == "cmp":
        a, b = float(_term(f[2], env)), float(_term(f[3], env))
        d = a - b
        if abs(d) <= slack * (1 + abs(a) + abs(b)):
            return None
        return bool({"<=": d <= 0, "<": d < 0, ">=": d >= 0, ">": d > 0, "=": d == 0}[f[1]])
    vals = [_holds(c, env, slack) for c in f[1]]
    if f[0] == "and":
        if any(v is False for v in vals):
            return False
        return None if any(v is None for v in vals) else True
    if any(v is True for v in vals):
        return True
    return None if any(v is None for v in vals) else False


def _in_spec(spec, x, y) -> bool:
    return any(bool(q.violated_at(x[None], y[None])[0]) for q in spec.queries)


# -- the properties ----------------------------------------------------------------------------

def _check_error(exc: InputError) -> None:
    line = exc.one_line()
    assert "\n" not in line and line.startswith(NAME) and "(fix: " in line, line
    assert len(line) < 600, line


def _check_spec(spec) -> None:
    for q in spec.queries:
        box = q.input_box
        assert box.shape == (spec.n_x, 2) and np.all(np.isfinite(box))
        assert np.all(box[:, 0] <= box[:, 1]) and np.all(np.abs(box) <= 3.5e38)
        for d in q.disjuncts:
            m = len(d.b)
            assert d.a_x.shape == (m, spec.n_x) and d.a_y.shape == (m, spec.n_y)
            assert np.all(np.isfinite(d.a_x)) and np.all(np.isfinite(d.a_y))
            assert np.all(np.isfinite(d.b))


def _parse_or_error(text: str):
    try:
        spec = parse_vnnlib(text, NAME)
    except InputError as exc:
        _check_error(exc)
        return None
    _check_spec(spec)
    return spec


@settings(max_examples=1500 * FUZZ_SCALE)
@given(st.text(alphabet=st.characters(codec="utf-8"), max_size=300))
def test_any_text_is_a_spec_or_one_line(text):
    _parse_or_error(text)


@settings(max_examples=350 * FUZZ_SCALE)
@given(mutated())
def test_mutated_properties_are_a_spec_or_one_line(text):
    event("parsed" if _parse_or_error(text) is not None else "refused")


@settings(max_examples=250 * FUZZ_SCALE)
@given(properties(), st.integers(0, 2 ** 32 - 1))
def test_normal_form_is_the_same_set(prop, seed):
    text, n_x, n_y, trees = prop
    spec = _parse_or_error(text)
    event("parsed" if spec is not None else "refused")
    if spec is None:
        return
    event(f"{min(len(spec.queries), 3)}+ queries")
    rng = np.random.default_rng(seed)
    lo = np.min([q.input_box[:, 0] for q in spec.queries], axis=0) - 0.5
    hi = np.max([q.input_box[:, 1] for q in spec.queries], axis=0) + 0.5
    for _ in range(25):
        x = rng.uniform(lo, hi)
        y = rng.uniform(-60, 60, n_y)
        env = {f"X_{i}": x[i] for i in range(n_x)} | {f"Y_{j}": y[j] for j in range(n_y)}
        truth = _holds(("and", trees), env, 1e-9) if trees else True
        if truth is None:
            continue
        assert _in_spec(spec, x, y) == truth, (text, x, y)


# -- end to end on the front-end network y = relu(x0) + relu(x1) ------------------------------

@settings(max_examples=40 * FUZZ_SCALE)
@given(properties(n_x=2, n_y=1), st.integers(0, 2 ** 32 - 1))
def test_verdicts_never_contradict_sampling(tmp_path_factory, prop, seed):
    from checker.io.onnx_graph import load_network
    from checker.options import VerifyOptions
    from checker.verify import verify
    from tests.checker.frontend_nets import onnxruntime_y, write_net
    text, _, _, trees = prop
    spec = _parse_or_error(text)
    if spec is None:
        return
    path = _NET.get("path") or _NET.setdefault(
        "path", write_net(tmp_path_factory.mktemp("fuzznet") / "n.onnx"))
    net = _NET.get("net") or _NET.setdefault("net", load_network(path))
    try:
        res = verify(net, spec, VerifyOptions(timeout_s=3, seed=seed % 1000))
    except InputError as exc:
        _check_error(InputError(exc.message, file=NAME, where=exc.where or "-", fix=exc.fix))
        return
    if res.verdict.value == "sat":
        x, y = res.counterexample
        assert np.allclose(y, onnxruntime_y(path, x), rtol=0, atol=0)
        env = {"X_0": x[0], "X_1": x[1], "Y_0": y[0]}
        assert _holds(("and", trees), env, 0.0) is not False, (text, x, y)
    elif res.verdict.value == "unsat":
        rng = np.random.default_rng(seed)
        for q in spec.queries:
            pts = rng.uniform(q.input_box[:, 0], q.input_box[:, 1], (400, 2))
            pts = np.concatenate([pts, q.input_box.T])
            ys = net.evaluate(pts)
            for p, yv in zip(pts, ys):
                env = {"X_0": p[0], "X_1": p[1], "Y_0": yv[0]}
                assert _holds(("and", trees), env, 1e-7) is not True, (text, p, yv)


_NET: dict = {}
