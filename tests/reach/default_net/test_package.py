"""The package surface: exports, and importing it stays light (no torch, no onnx)."""
from __future__ import annotations

import subprocess
import sys

import reach.default_net as dn


def test_all_exports_exist() -> None:
    for name in dn.__all__:
        assert hasattr(dn, name), name


def test_import_is_light() -> None:
    code = ("import sys, reach.default_net as d; d.default_network_path(); "
            "print(any(m in sys.modules for m in ('torch', 'onnx', 'onnxruntime')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_paths_point_into_the_package() -> None:
    assert dn.default_network_path().endswith("reach/default_net/taxinet_default.onnx")
    assert dn.provenance_path().endswith("reach/default_net/provenance.json")
