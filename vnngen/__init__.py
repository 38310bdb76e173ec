"""vnngen: the per-cell conformance queries of a reach analysis as VNN-COMP benchmarks.

``vnngen export`` (``vnngen.layout``) writes a benchmark folder; ``vnngen check``
(``vnngen.check``) validates one; :func:`query_for_cell` gives one cell's query in memory
(a ``checker.spec.Spec`` plus the network), for ``checker verify cell_K --run RUN``.

The names below load on first use (PEP 562), so ``vnngen --help`` and ``import vnngen.cli``
do not pull in numpy and onnx.
"""
from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "ExportOptions": "vnngen.layout", "ExportSummary": "vnngen.layout",
    "export_benchmark": "vnngen.layout",
    "CellModel": "vnngen.models", "ModelSet": "vnngen.models", "load_models": "vnngen.models",
    "models_from_run": "vnngen.models",
    "Domain": "vnngen.forms", "Form": "vnngen.forms",
    "CellQuery": "vnngen.properties", "build_query": "vnngen.properties",
    "CellQueryBundle": "vnngen.query", "query_for_cell": "vnngen.query",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    """Import the module that defines ``name`` on first access (PEP 562)."""
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'vnngen' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
