"""Imports point one way (STYLE.md §1): sets pull no heavy deps, checker never imports reach."""
from __future__ import annotations

import subprocess
import sys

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


@pytest.mark.parametrize("pkg", ["checker", "checker.verify", "checker.cli"])
def test_checker_does_not_import_reach(pkg):
    assert not any(m == "reach" or m.startswith("reach.") for m in _modules_after(f"import {pkg}"))


def test_checker_cpu_path_does_not_import_torch():
    # one fresh process per VNN-COMP instance: `import torch` alone costs ~1.7 s here
    assert "torch" not in _modules_after("import checker.cli")
