"""The competition tools' readers, restated as tests, run on what this project ships.

None of these tools installs here, so each reader's conventions are written down from its
source (read, not copied) and applied to the exported files. Sources:

- nnenum ``src/nnenum/vnnlib.py`` (``read_statements``, ``read_vnnlib_simple``,
  ``update_rv_tuple``) and the organisers' scoring copy ``vnncomp2022_results/SCORING/vnnlib.py``
  (``read_vnnlib_simple``): a statement that is neither a declaration, ``(assert (OP A B))`` nor
  ``(assert (or (and (OP A B)+)+))`` fails ("failed parsing line");
- alpha-beta-CROWN ``complete_verifier/read_vnnlib.py``: the same shapes, with optional spaces
  after ``assert``, ``or`` and ``and``; variables counted from the declarations;
- NeuralSAT ``neuralsat-pt201/util/spec/read_vnnlib.py``: the same shapes, but a statement that
  does not match is *skipped* ("Skipped parsing line"), and the variable counts come from the
  first ``X_i`` / ``Y_i`` of each statement; the file name must end in ``.vnnlib``;
- nnenum ``src/nnenum/onnx_network.py`` ``load_onnx_network_optimized``: one free input tensor,
  each tensor read by one node whose first input it is, Add/Sub/Flatten/MatMul/Relu/Gemm only,
  Gemm attributes alpha = beta = 1.0 and transB = 1 only, weights read from float32
  ``raw_data``; ``load_onnx_network``: Settings.ONNX_WHITELIST, at least one Relu, float32 input;
- scoring ``SCORING/counterexamples.py`` ``get_ce_diff``: the counterexample ``((X_0 v) ...
  (Y_0 v) ...)`` lists every X_i then every Y_j in order; onnxruntime on X must give Y within
  1e-4 (inf-norm), and (X, Y) must violate the property within 1e-4.
"""
from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import pytest

from tests.conftest import LINEARIZENN
from tests.vnngen.conftest import synthetic_models
from vnngen.cli import main as vnngen_main
from vnngen.network import run_onnx

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "benchmarks" / "vnncomp_taxinet_default"


# ---------------------------------------------------------------- property readers

def statements(text: str) -> list[str]:
    """read_statements: drop `;` comments, join lines until balanced, squeeze spaces."""
    out, cur, depth = [], "", 0
    for line in text.splitlines():
        line = line.split(";")[0].strip()
        if not line:
            continue
        depth += line.count("(") - line.count(")")
        assert depth >= 0, "mismatched parenthesis"
        cur = (cur + " " + line) if cur else line
        if depth == 0:
            out.append(cur)
            cur = ""
    if cur:
        out.append(cur)
    return [" ".join(s.split()).replace("( ", "(").replace(") ", ")") for s in out]


CMP = r"\((<=|>=) (\S+) (\S+)\)"
SHAPES = {   # reader -> (declaration, single comparison, disjunction); the readers' regexes
    "nnenum": (r"^\(declare-const (X|Y)_(\S+) Real\)$", r"^\(assert " + CMP + r"\)$",
               r"^\(assert \(or (\(and (" + CMP + r")+\))+\)\)$"),
    "scoring": (r"^\(declare-const (X|Y)_(\S+) Real\)$", r"^\(assert " + CMP + r"\)$",
                r"^\(assert \(or (\(and (" + CMP + r")+\))+\)\)$"),
    "abcrown": (r"^\(declare-const (X|Y)_(\S+) Real\)$", r"^\(assert\s* " + CMP + r"\)$",
                r"^\(assert\s* \(or\s* (\(and\s*(" + CMP + r")+\))+\)\)$"),
    "neuralsat": (r"^\(declare-const (X|Y)_(\S+) Real\)$", r"^\(assert " + CMP + r"\)$",
                  r"^\(assert \(or (\(and\s*(" + CMP + r")+\))+\)\)$"),
}


def _constraint(box, rows, op, a, b, n_x, n_y):
    """update_rv_tuple: X_i against a number is a bound; else a row of mat.y <= rhs."""
    if a.startswith("X_"):
        i = int(a[2:])
        assert not b.startswith(("X", "Y")) and 0 <= i < n_x, "input constraints must be box"
        if op == "<=":
            box[i][1] = min(box[i][1], float(b))
        else:
            box[i][0] = max(box[i][0], float(b))
        assert box[i][0] <= box[i][1], "empty range"
        return
    if op == ">=":
        a, b = b, a
    row, rhs = [0.0] * n_y, 0.0
    if a.startswith("Y_") and b.startswith("Y_"):
        row[int(a[2:])], row[int(b[2:])] = 1.0, -1.0
    elif a.startswith("Y_"):
        row[int(a[2:])], rhs = 1.0, float(b)
    else:
        assert b.startswith("Y_")
        row[int(b[2:])], rhs = -1.0, -float(a)
    rows.append((row, rhs))


def read(reader: str, path: Path, n_x: int | None = None, n_y: int | None = None):
    """The reader's result: list of (box, [rows...]) per disjunct; AssertionError = rejected."""
    decl_re, simple_re, dnf_re = (re.compile(r) for r in SHAPES[reader])
    if reader == "neuralsat":
        assert path.suffix == ".vnnlib"
    lines = statements(path.read_text())
    if reader == "abcrown":
        lines = [ln.replace("< ", "<= ") for ln in lines]
    if reader in ("abcrown", "neuralsat") or n_x is None:
        n_x = n_y = 0
        for ln in lines:
            if reader == "neuralsat":         # first X_ / Y_ of every statement
                for kind in "XY":
                    m = re.findall(kind + r"_(\d+)", ln)
                    if m and kind == "X":
                        n_x = max(n_x, int(m[0]) + 1)
                    elif m:
                        n_y = max(n_y, int(m[0]) + 1)
            else:
                d = decl_re.findall(ln)
                if d:
                    kind, idx = d[0]
                    if kind == "X":
                        n_x = max(n_x, int(idx) + 1)
                    else:
                        n_y = max(n_y, int(idx) + 1)
    specs = [([[-np.inf, np.inf] for _ in range(n_x)], [])]
    for ln in lines:
        if decl_re.findall(ln):
            continue
        g = simple_re.findall(ln)
        if g:
            for box, rows in specs:
                _constraint(box, rows, *g[0], n_x, n_y)
            continue
        if not dnf_re.findall(ln):
            assert reader == "neuralsat", f"failed parsing line: {ln}"
            continue                          # NeuralSAT: "Skipped parsing line"
        tokens = ln.replace("(", " ").replace(")", " ").split()[2:]
        conjuncts = " ".join(tokens).split("and")[1:]
        new = []
        for box, rows in specs:
            for c in conjuncts:
                b2, r2 = [list(v) for v in box], list(rows)
                toks = c.split()
                for k in range(len(toks) // 3):
                    _constraint(b2, r2, *toks[3 * k:3 * k + 3], n_x, n_y)
                new.append((b2, r2))
        specs = new
    for box, _ in specs:
        assert all(np.isfinite(lo) and np.isfinite(hi) for lo, hi in box), "unbounded input"
    return specs, n_x, n_y


def assert_every_reader_takes(path: Path, n_x: int, n_y: int) -> None:
    for reader in SHAPES:
        specs, rx, ry = read(reader, path, n_x, n_y)
        assert (rx, ry) == (n_x, n_y), (reader, path.name, rx, ry)
        assert specs and all(rows for _, rows in specs), f"{reader}: empty output property"


# ---------------------------------------------------------------- nnenum's ONNX loaders

WHITELIST = {"Add", "AveragePool", "Constant", "Concat", "Conv", "Flatten", "Gather", "Gemm",
             "MatMul", "Mul", "Reshape", "Relu", "Shape", "Sub", "Unsqueeze"}


def nnenum_optimized_load(model):
    """load_onnx_network_optimized, restated: the list of numpy layers it would build."""
    g = model.graph
    inits = {t.name: t for t in g.initializer}
    read_names = [i for n in g.node for i in n.input]
    produced = [o for n in g.node for o in n.output]
    free = [i for i in read_names if i not in inits and i not in produced]
    assert len(set(free)) == 1, f"multiple onnx network inputs {sorted(set(free))}"
    assert len(g.output) == 1

    def consumer(name):
        found = [n for n in g.node if name in n.input]
        assert len(found) <= 1, f"multiple onnx nodes accept network input {name}"
        return found[0] if found else None

    def f32(t):
        assert t.data_type == onnx.TensorProto.FLOAT and t.raw_data
        return np.frombuffer(t.raw_data, dtype="<f4").reshape(tuple(t.dims)).astype(float)

    layers, cur = [], free[0]
    node = consumer(cur)
    while node is not None:
        assert node.input[0] == cur, "input[0] should be previous output"
        op = node.op_type
        if op in ("Add", "Sub"):
            b = f32(inits[node.input[1]])
            layers.append(("add", -b if op == "Sub" else b))
        elif op == "MatMul":
            layers.append(("matmul", f32(inits[node.input[1]])))
        elif op == "Relu":
            assert layers, "expected previous layer before relu layer"
            layers.append(("relu",))
        elif op == "Gemm":
            assert len(node.input) == 3
            w, b = f32(inits[node.input[1]]), f32(inits[node.input[2]])
            for a in node.attribute:
                assert a.name in ("alpha", "beta", "transB"), "general Gemm node unsupported"
                if a.name in ("alpha", "beta"):
                    assert a.f == 1.0
                else:
                    assert a.i == 1
            layers.append(("gemm", w, b))
        else:
            raise AssertionError(f"unsupported onnx op_type {op}")
        assert len(node.output) == 1
        cur = node.output[0]
        node = consumer(cur)
    assert cur == g.output[0].name, "output without node is not network output"
    return layers


def nnenum_whitelist_rules(model):
    """load_onnx_network's own asserts (the splitting at the Relus runs onnxruntime)."""
    g = model.graph
    inits = {t.name for t in g.initializer}
    inputs = [i for i in g.input if i.name not in inits]
    assert len(inputs) == 1 and len(g.output) == 1
    assert inputs[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT
    assert all(n.op_type in WHITELIST for n in g.node)
    assert any(n.op_type == "Relu" for n in g.node), "expected at least one relu layer"


def evaluate(layers, x):
    h = np.asarray(x, dtype=float)
    for la in layers:
        if la[0] == "gemm":
            h = h @ la[1].T + la[2]
        elif la[0] == "matmul":
            h = h @ la[1]
        elif la[0] == "add":
            h = h + la[1]
        else:
            h = np.maximum(h, 0.0)
    return h


def assert_nnenum_loads(path: Path, box) -> None:
    model = onnx.load(str(path))
    onnx.checker.check_model(model)
    nnenum_whitelist_rules(model)
    layers = nnenum_optimized_load(model)
    box = np.asarray(box, dtype=float)
    x = box[:, 0] + np.random.default_rng(0).random((6, len(box))) * (box[:, 1] - box[:, 0])
    x = x.astype(np.float32).astype(float)
    np.testing.assert_allclose(evaluate(layers, x), run_onnx(model, x), atol=1e-4)


def _box_of(path: Path, n_x: int):
    specs, _, _ = read("nnenum", path, n_x, 2)
    return specs[0][0]


def assert_folder(folder: Path) -> int:
    """Every instance of an instances.csv folder: readers take the property, nnenum the net."""
    rows = [ln.split(",") for ln in (folder / "instances.csv").read_text().splitlines()]
    assert rows and not rows[0][2].strip().isalpha()           # no header
    for onnx_rel, prop_rel, _ in rows:
        model = onnx.load(str(folder / onnx_rel))
        n_x = int(np.prod([d.dim_value for d in model.graph.input[0].type.tensor_type.shape.dim]))
        n_y = int(np.prod([d.dim_value for d in model.graph.output[0].type.tensor_type.shape.dim]))
        assert_every_reader_takes(folder / prop_rel, n_x, n_y)
        assert_nnenum_loads(folder / onnx_rel, _box_of(folder / prop_rel, n_x))
    return len(rows)


# ---------------------------------------------------------------- the tests

@pytest.fixture
def models12(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps(synthetic_models([0, 5, 129, 8000])))
    return p


@pytest.mark.parametrize("form", ["portable", "percell"])
def test_exports_every_reader_takes(tmp_path, tiny_net, models12, form):
    out = tmp_path / form
    assert vnngen_main(["export", "--models", str(models12), "--form", form, "--network",
                        str(tiny_net), "--out", str(out), "--no-progress"]) == 0
    assert assert_folder(out) == 4


def test_skip_form_is_refused_as_the_readers_would(tmp_path, tiny_net, models12):
    """Negative control: the linear-term property fails nnenum / abcrown / scoring and leaves
    NeuralSAT an empty output property; the skip network reads its input twice."""
    out = tmp_path / "skip"
    assert vnngen_main(["export", "--models", str(models12), "--network", str(tiny_net),
                        "--form", "skip", "--out", str(out), "--no-progress"]) == 0
    prop = next((out / "vnnlib").iterdir())
    for reader in ("nnenum", "abcrown", "scoring"):
        with pytest.raises(AssertionError, match="failed parsing line"):
            read(reader, prop, 4, 5)
    specs, _, _ = read("neuralsat", prop)
    assert not any(rows for _, rows in specs)
    with pytest.raises(AssertionError, match="multiple onnx nodes accept"):
        nnenum_optimized_load(onnx.load(str(next((out / "onnx").iterdir()))))


@pytest.mark.shared
def test_linearizenn_2024_networks_fail_nnenum(tmp_path):
    """Why the portable form exists: the 2024 networks reuse the input after the ReLUs."""
    if not LINEARIZENN.exists():
        pytest.skip("../shared absent")
    model = onnx.load(str(LINEARIZENN / "onnx" / "AllInOne_10_10.onnx"))
    with pytest.raises(AssertionError, match="multiple onnx"):
        nnenum_optimized_load(model)
    assert_every_reader_takes(LINEARIZENN / "vnnlib" / "prop_10_10.vnnlib", 4, 2)


def _small_copy(tmp_path: Path, n_sat: int = 2, n_unsat: int = 2) -> Path:
    """A clean copy of the shipped folder's committed files with a smaller draw."""
    if not (SHIPPED / "benchmark.json").is_file():
        pytest.skip("the shipped folder is not calibrated")
    dst = tmp_path / "bench"
    dst.mkdir()
    for name in ("generate_properties.py", "LICENSE", "README.md"):
        shutil.copy(SHIPPED / name, dst / name)
    shutil.copytree(SHIPPED / "network", dst / "network")
    cfg = json.loads((SHIPPED / "benchmark.json").read_text())
    cfg.update(n_sat=n_sat, n_unsat=n_unsat)
    (dst / "benchmark.json").write_text(json.dumps(cfg))
    return dst


def _generate(folder: Path, seed: int) -> dict:
    """Run the folder's generator as the organisers do (no PYTHONPATH, isolated mode)."""
    proc = subprocess.run([sys.executable, "-I", "generate_properties.py", str(seed)],
                          cwd=folder, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file() and p.parts[len(folder.parts)] in ("1.0", "2.0")}


def test_shipped_generator_is_reproducible_and_seeded(tmp_path):
    folder = _small_copy(tmp_path)
    first = _generate(folder, 0)
    assert first == _generate(folder, 0)                       # byte-identical
    other = _generate(folder, 1)
    assert set(other) != set(first) or other != first          # other cells / regions
    again = _generate(folder, 0)
    assert again == first                                      # stale files of seed 1 removed
    assert not any(k.endswith(".gz") for k in first)
    for v in ("1.0", "2.0"):
        total = sum(float(r.split(",")[2]) for r in
                    (folder / v / "instances.csv").read_text().splitlines())
        assert total <= 6 * 3600
    assert assert_folder(folder / "1.0") == 4
    text = next((folder / "2.0" / "vnnlib").iterdir()).read_text()
    assert "(vnnlib-version <2.0>)" in text and "X[3]" in text


def test_shipped_generator_is_what_the_builder_writes(tmp_path):
    """The committed generate_properties.py is byte-identical to write_generator's output
    (_portable inlined above _submission_generator): an edit to either source without
    `make benchmark-folder` leaves the shipped folder drawing with stale code."""
    from vnngen.submission import write_generator
    built = Path(write_generator(str(tmp_path))).read_bytes()
    shipped = (SHIPPED / "generate_properties.py").read_bytes()
    assert built == shipped, ("benchmarks/vnncomp_taxinet_default/generate_properties.py differs "
                              "from vnngen's generator; rerun `make benchmark-folder`")


def test_generator_source_is_python38_numpy_onnx_only():
    import ast
    src = (SHIPPED / "generate_properties.py").read_text()
    tree = ast.parse(src, feature_version=(3, 8))
    mods = {a.name.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.Import)
            for a in n.names}
    mods |= {n.module.split(".")[0] for n in ast.walk(tree)
             if isinstance(n, ast.ImportFrom) and n.module}
    assert mods <= {"__future__", "json", "os", "sys", "fractions", "numpy", "onnx"}, mods


def _scoring_check(onnx_path: Path, prop: Path, ce_text: str, tol: float = 1e-4) -> bool:
    """get_ce_diff + is_specification_vio, restated."""
    content = ce_text.replace("\n", " ").strip()
    assert content[0] == "(" and content[-1] == ")"
    xs, ys = [], []
    for part in content[1:-1].split(")"):
        part = part.strip()
        if not part:
            continue
        assert part[0] == "("
        name, num = part[1:].split(" ")
        target = xs if name.startswith("X_") else ys
        assert int(name[2:]) == len(target)
        target.append(float(num))
    model = onnx.load(str(onnx_path))
    out = run_onnx(model, np.asarray([xs]))[0]
    if not np.max(np.abs(out - np.asarray(ys))) < tol:
        return False
    specs, _, _ = read("scoring", prop, len(xs), len(ys))
    for box, rows in specs:
        if all(lo - tol <= x <= hi + tol for (lo, hi), x in zip(box, xs)):
            for row, rhs in rows:
                if np.dot(row, ys) <= rhs + tol:
                    return True
    return False


def test_sat_witness_as_a_scoring_counterexample(tmp_path):
    """A drawn sat instance's witness, with Y from onnxruntime, passes the scoring checks."""
    from vnngen.submission_text import counterexample_text as _counterexample_text
    folder = _small_copy(tmp_path, n_sat=2, n_unsat=0)
    _generate(folder, 3)
    sys.path.insert(0, str(folder))
    try:
        import importlib
        gp = importlib.import_module("generate_properties")
        cfg = json.loads((folder / "benchmark.json").read_text())
        insts = gp.draw(cfg, 3)
        layers = gp.affine_chain(onnx.load(str(folder / cfg["network"])))
        rows = (folder / "1.0" / "instances.csv").read_text().splitlines()
        for inst, row in zip(insts, rows):
            onnx_rel, prop_rel, _ = row.split(",")
            x = gp.build_instance(inst, cfg, layers)["witness_x"]
            net = folder / "1.0" / onnx_rel
            y = run_onnx(onnx.load(str(net)), np.asarray([x]))[0]
            assert _scoring_check(net, folder / "1.0" / prop_rel, _counterexample_text(x, y))
            assert not _scoring_check(net, folder / "1.0" / prop_rel,
                                      _counterexample_text(x, y + 1e-3))   # Y must match ort
    finally:
        sys.path.remove(str(folder))
        sys.modules.pop("generate_properties", None)


@pytest.mark.skipif(not os.environ.get("ORGANISER_PYTHON"),
                    reason="set ORGANISER_PYTHON to a Python 3.8 with numpy 1.23.5, onnx 1.14.0")
def test_generator_at_the_organisers_pins_gives_the_same_bytes(tmp_path):
    """The organisers' pins (Python 3.8, numpy 1.23.5, onnx 1.14.0) draw the same files."""
    folder = _small_copy(tmp_path)
    ours = _generate(folder, 5)
    proc = subprocess.run([os.environ["ORGANISER_PYTHON"], "-I", "generate_properties.py", "5"],
                          cwd=folder, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    theirs = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
              if p.is_file() and p.parts[len(folder.parts)] in ("1.0", "2.0")}
    assert theirs == ours
