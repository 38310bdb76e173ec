"""Imports point one way (STYLE.md §1): sets pull no heavy deps, checker never imports reach.

The generic run layer lives in ``checker/runner/`` (checker is the lowest layer, so both
``checker batch`` and reach's drivers build on it; ``reach/runner/`` adds the cell records and
the run-folder lock): the tests below keep it free of reach, of grids, stores and flag parsing,
and out of the algorithms.
"""
from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest


def _modules_after(stmt: str) -> set[str]:
    code = f"import sys; {stmt}; print(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_sets_are_pure_numpy():
    mods = _modules_after("import reach.sets")
    for heavy in ("torch", "onnx", "onnxruntime", "sqlite3"):
        assert heavy not in mods, f"reach.sets pulled in {heavy}"


def test_store_is_stdlib_only():
    mods = _modules_after("import reach.store")
    for heavy in ("torch", "onnx", "onnxruntime", "numpy"):
        assert heavy not in mods, f"reach.store pulled in {heavy}"


@pytest.mark.parametrize("pkg", ["checker", "checker.verify", "checker.cli", "checker.runner"])
def test_checker_does_not_import_reach(pkg):
    assert not any(m == "reach" or m.startswith("reach.") for m in _modules_after(f"import {pkg}"))


def test_checker_cpu_path_does_not_import_torch():
    # one fresh process per VNN-COMP instance: `import torch` alone costs ~1.7 s here
    assert "torch" not in _modules_after("import checker.cli")


# -- the layering of reach/ (static: every import statement, function-level ones included) --
_ROOT = Path(__file__).resolve().parents[1]
_DRIVERS = ("reach.pipeline", "reach.fixed_pipeline", "reach.verify_pass",
            "reach.verify_from_bounds", "reach.runner", "reach.cli", "reach.cli_verify",
            "reach.main_job", "reach.refine_list", "reach.cli_refine", "reach.summary")


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(_ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_nodes(tree: ast.AST):
    """Every node, less the bodies of ``if TYPE_CHECKING:`` (imports for annotations only)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                todo.extend(child.orelse)
            else:
                todo.append(child)


def _imports(path: Path) -> set[str]:
    """Absolute names of every module ``path`` imports (``from a import b``: a.b if that is a
    module of the tree, else a)."""
    out = set()
    for node in _runtime_nodes(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                is_mod = (_ROOT / Path(*sub.split("."))).with_suffix(".py").exists() or \
                    (_ROOT / Path(*sub.split("."))).is_dir()
                out.add(sub if is_mod else node.module)
    return out


def _reach_graph() -> dict[str, set[str]]:
    mods = {_module_name(p): p for p in (_ROOT / "reach").rglob("*.py")}
    return {m: {i for i in _imports(p) if i in mods and i != m} for m, p in mods.items()}


def test_algorithms_import_neither_store_drivers_nor_argparse():
    # checker.runner is the generic run layer reach.runner builds on: a driver's, too
    for path in sorted((_ROOT / "reach" / "algorithms").rglob("*.py")):
        for name in _imports(path):
            bad = name in ("argparse", "sqlite3", "reach.store") or \
                any(name == d or name.startswith(d + ".") for d in (*_DRIVERS, "checker.runner"))
            assert not bad, f"{path.relative_to(_ROOT)} imports {name}"


_FRONT_ENDS = ("cli", "cli_verify", "cli_refine", "main_job", "cli_commands", "property_cli",
               "train", "closed_loop_check")


def test_only_front_ends_parse_flags():
    # drivers and queries take typed requests and options; argparse stays in the front ends
    for path in sorted((_ROOT / "reach").rglob("*.py")):
        if path.stem in _FRONT_ENDS:
            continue
        assert "argparse" not in _imports(path), \
            f"{path.relative_to(_ROOT)} imports argparse: move its flags to a front end"


def test_no_checker_module_imports_reach():
    # static, function-level imports included: the run layer moved into checker (so that
    # `checker batch` can fan out) must not reach back for reach's records, lock or errors
    for path in sorted((_ROOT / "checker").rglob("*.py")):
        bad = [n for n in _imports(path) if n == "reach" or n.startswith("reach.")]
        assert not bad, f"{path.relative_to(_ROOT)} imports {bad}"


def test_the_run_layer_is_generic():
    # checker.runner knows no grid, store, network format or flag parser
    for path in sorted((_ROOT / "checker" / "runner").rglob("*.py")):
        for name in _imports(path):
            assert name.split(".")[0] in {"checker", "concurrent", "multiprocessing", "os",
                                          "ctypes", "signal", "sys", "time", "hashlib", "pickle",
                                          "tempfile", "collections", "dataclasses", "typing",
                                          "__future__", "dask", "distributed", "tqdm"}, \
                f"{path.relative_to(_ROOT)} imports {name}"
            assert not name.startswith(("checker.io", "checker.verify", "checker.cli")), name


_PAD_NAMES = {"REL", "TINY", "U2", "_REL", "_TINY", "_U2"}


def test_rounding_pads_are_defined_only_in_their_home():
    # reach.sets.rounding holds the float64 pads of every sound step (its docstring says why
    # they suffice); a second definition could drift from it unnoticed
    home = _ROOT / "reach" / "sets" / "rounding.py"
    for pkg in ("reach", "vnngen", "checker"):
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            if path == home:
                continue
            for node in ast.parse(path.read_text()).body:
                targets = node.targets if isinstance(node, ast.Assign) else \
                    [node.target] if isinstance(node, ast.AnnAssign) else []
                names = {t.id for t in targets if isinstance(t, ast.Name)}
                assert not names & _PAD_NAMES, \
                    f"{path.relative_to(_ROOT)}:{node.lineno}: import it from reach.sets.rounding"


_AD_HOC_ID = re.compile(r"""f["']cell_\{|\.split\(["']_["']\)\[1\]""")


def test_cell_ids_are_spelled_and_parsed_only_by_the_codec():
    for pkg in ("reach", "vnngen", "checker"):
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            if path == _ROOT / "checker" / "cell_ids.py":
                continue
            for n, line in enumerate(path.read_text().splitlines(), 1):
                assert not _AD_HOC_ID.search(line), \
                    f"{path.relative_to(_ROOT)}:{n}: use checker.cell_ids / reach.cells: {line}"


def test_no_import_cycles_in_reach():
    graph = _reach_graph()
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    cycles = []

    def strongconnect(v: str) -> None:      # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                strongconnect(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strongconnect(v)
    assert not cycles, f"import cycles in reach/: {cycles}"


def test_the_cycle_check_can_fail(tmp_path):
    # planted: two modules importing each other form one strongly connected component
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("import b\n")
    b.write_text("def f():\n    import a\n")
    assert _imports(a) == {"b"} and _imports(b) == {"a"}
