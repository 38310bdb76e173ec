"""Imports point one way (STYLE.md §1): the layers of reach/, and what import-linter cannot say.

The directions themselves are import-linter contracts in ``pyproject.toml`` (layers of reach/,
independent passes, a pure engine, flags parsed only in front ends, checker free of reach, no
cycles), run here by :func:`test_import_linter_contracts_hold`. By hand: what a package pulls in
at import time (sets pure numpy, the store stdlib only, the checker's CPU path free of torch),
the depth of the import chains (``python tests/test_architecture.py`` prints the deepest), the
run layer's allow-list of imports, and where the rounding pads and cell ids may be spelled.

The generic run layer lives in ``checker/runner/`` (checker is the lowest layer, so both
``checker batch`` and reach's passes build on it; ``reach/runner/`` adds the cell records).
"""
from __future__ import annotations

import ast
import os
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
    mods = _modules_after("import reach.store.run_store")
    for heavy in ("torch", "onnx", "onnxruntime", "numpy"):
        assert heavy not in mods, f"reach.store.run_store pulled in {heavy}"


@pytest.mark.parametrize("pkg", ["checker", "checker.verify", "checker.cli", "checker.runner"])
def test_checker_does_not_import_reach(pkg):
    assert not any(m == "reach" or m.startswith("reach.") for m in _modules_after(f"import {pkg}"))


def test_checker_cpu_path_does_not_import_torch():
    # one fresh process per VNN-COMP instance: `import torch` alone costs ~1.7 s here
    assert "torch" not in _modules_after("import checker.cli")


# -- the import graph of reach/ (static: every import statement, function-level ones included
# unless ``module_level_only``); import-linter checks the layers, this measures their depth --
_ROOT = Path(__file__).resolve().parents[1]


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(_ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_nodes(tree: ast.AST, module_level_only: bool = False):
    """Every node, less the bodies of ``if TYPE_CHECKING:`` (imports for annotations only)
    and, with ``module_level_only``, less function bodies (imports run only when called)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                todo.extend(child.orelse)
            elif module_level_only and isinstance(child, (ast.FunctionDef,
                                                           ast.AsyncFunctionDef, ast.Lambda)):
                continue
            else:
                todo.append(child)


def _imports(path: Path, module_level_only: bool = False) -> set[str]:
    """Absolute names of every module ``path`` imports (``from a import b``: a.b if that is a
    module of the tree, else a)."""
    out = set()
    for node in _runtime_nodes(ast.parse(path.read_text()), module_level_only):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for a in node.names:
                sub = f"{node.module}.{a.name}"
                is_mod = (_ROOT / Path(*sub.split("."))).with_suffix(".py").exists() or \
                    (_ROOT / Path(*sub.split("."))).is_dir()
                out.add(sub if is_mod else node.module)
    return out


def import_graph(package: str = "reach", module_level_only: bool = False
                 ) -> dict[str, set[str]]:
    """module -> the modules of ``package`` it imports (a package's import is its
    ``__init__``'s; the parent packages Python imports on the way are not counted)."""
    mods = {_module_name(p): p for p in (_ROOT / package).rglob("*.py")}
    return {m: {i for i in _imports(p, module_level_only) if i in mods and i != m}
            for m, p in mods.items()}


def deepest_chain(graph: dict[str, set[str]]) -> tuple[str, ...]:
    """The longest import chain a -> b -> ... of ``graph`` (the graph must be acyclic)."""
    memo: dict[str, tuple[str, ...]] = {}

    def longest(m: str) -> tuple[str, ...]:
        if m not in memo:
            memo[m] = (m,) + max((longest(n) for n in sorted(graph[m])), key=len, default=())
        return memo[m]
    return max((longest(m) for m in sorted(graph)), key=len, default=())


# a pass, a proof step, the cell step, one step of the method, the system, its parts: e.g.
# passes.from_bounds -> engine.proofs.bounded_u_step -> engine.cell_step -> engine.abstraction.
# linearize -> systems.closed_loop -> systems.grid. What keeps it there: the engine's reach
# step needs only the plant's interface (systems.plant), not the system's description; the
# Taylor weights (reach_step.taylor_coefficients) import nothing; the sampled start states
# (abstraction.samples) are below the simulations; a pass's workers get the built system
# (scaffold.CellSpec), so the scaffold needs no registry; the report's figures take a loaded
# run (report.run_views reads it)
MAX_CHAIN = 6


def test_import_chains_in_reach_are_short():
    # the floors a reader climbs from the command to the ground: at most MAX_CHAIN modules on
    # any chain of module-level imports (what `import` runs; function-level imports load on call)
    chain = deepest_chain(import_graph("reach", module_level_only=True))
    assert len(chain) <= MAX_CHAIN, f"{len(chain)} modules: {' -> '.join(chain)}"


def test_the_chain_measure_can_fail(tmp_path, monkeypatch):
    # planted: four modules importing each other in a line give a chain of four
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name, nxt in (("a", "b"), ("b", "c"), ("c", "d"), ("d", None)):
        (pkg / f"{name}.py").write_text(f"from pkg import {nxt}\n" if nxt else "")
    (pkg / "e.py").write_text("def f():\n    from pkg import a\n")
    monkeypatch.setattr(sys.modules[__name__], "_ROOT", tmp_path)
    assert deepest_chain(import_graph("pkg", module_level_only=True)) == \
        ("pkg.a", "pkg.b", "pkg.c", "pkg.d")
    assert len(deepest_chain(import_graph("pkg"))) == 5       # e -> a -> b -> c -> d


def test_import_linter_contracts_hold():
    # the layers of reach/, independent passes, an engine free of store and CLI, no cycles,
    # checker free of reach and vnngen: [tool.importlinter] in pyproject.toml
    lint = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(lint), "--config", str(_ROOT / "pyproject.toml"), "--no-cache"],
                         capture_output=True, text=True, cwd=_ROOT)
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]


def test_the_contracts_can_fail(tmp_path):
    # planted: a lower layer importing a higher one breaks a layers contract
    pkg = tmp_path / "planted"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "low.py").write_text("import planted.high\n")
    (pkg / "high.py").write_text("")
    cfg = tmp_path / "contracts.toml"
    cfg.write_text('[tool.importlinter]\nroot_packages = ["planted"]\n\n'
                   '[[tool.importlinter.contracts]]\nname = "planted"\ntype = "layers"\n'
                   'layers = ["planted.high", "planted.low"]\n')
    lint = Path(sys.executable).with_name("lint-imports")
    out = subprocess.run([str(lint), "--config", str(cfg), "--no-cache"], capture_output=True,
                         text=True, cwd=tmp_path, env={**os.environ, "PYTHONPATH": str(tmp_path)})
    assert out.returncode != 0 and "planted.low -> planted.high" in out.stdout, out.stdout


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


def _public_names(module: str) -> set[str]:
    """``__all__`` of ``module`` (a module or package of this tree)."""
    path = _ROOT / Path(*module.split("."))
    path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
    for node in ast.parse(path.read_text()).body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", "") == "__all__"
                                                for t in node.targets):
            return set(ast.literal_eval(node.value))
    return set()


def test_perf_uses_only_public_names_of_reach():
    # a measurement script must not depend on an internal that a refactor may rename: what it
    # imports from reach is in that module's __all__ (a module of the tree is always fine)
    bad = []
    for path in sorted((_ROOT / "perf").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("reach."):
                names = _public_names(node.module)
                for a in node.names:
                    sub = f"{node.module}.{a.name}"
                    if (_ROOT / Path(*sub.split("."))).with_suffix(".py").exists() or \
                            (_ROOT / Path(*sub.split("."))).is_dir():
                        continue
                    if a.name not in names:
                        bad.append(f"{path.name}:{node.lineno}: {sub}")
    assert not bad, "perf/ imports reach internals: " + ", ".join(bad)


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
                    f"{path.relative_to(_ROOT)}:{n}: use checker.cell_ids / reach.base.cells: {line}"


if __name__ == "__main__":     # python tests/test_architecture.py: the deepest chains now
    for level in (True, False):
        chain = deepest_chain(import_graph("reach", module_level_only=level))
        print(f"{'module-level' if level else 'all imports '}: {len(chain)} modules: "
              + " -> ".join(chain))
