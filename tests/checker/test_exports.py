"""`checker.__all__` resolves, and `import checker` stays cheap (names load on first use)."""
from __future__ import annotations

import subprocess
import sys

import checker
import checker.vnncomp


def test_every_exported_name_resolves():
    for name in checker.__all__:
        assert getattr(checker, name) is not None, name
    assert set(checker.__all__) <= set(dir(checker))
    for name in checker.vnncomp.__all__:
        assert callable(getattr(checker.vnncomp, name))


def test_import_checker_loads_nothing_heavy():
    code = "import sys, checker, checker.cli; print(' '.join(sorted(sys.modules)))"
    mods = set(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                              check=True).stdout.split())
    for heavy in ("numpy", "onnx", "onnxruntime", "torch", "highspy", "reach", "vnngen"):
        assert heavy not in mods, heavy
