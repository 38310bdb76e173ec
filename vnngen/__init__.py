"""vnngen: the per-cell conformance queries of a reach analysis as VNN-COMP benchmarks.

``vnngen export`` (``vnngen.layout``) writes a benchmark folder; ``vnngen check``
(``vnngen.check``) validates one; :func:`query_for_cell` gives one cell's query in memory
(a ``checker.spec.Spec`` plus the network), for ``checker verify cell_K --run RUN``.
"""
from __future__ import annotations

from vnngen.layout import ExportOptions, ExportSummary, export_benchmark
from vnngen.models import CellModel, Domain, ModelSet, load_models, models_from_run
from vnngen.network import Form
from vnngen.properties import CellQuery, build_query
from vnngen.query import CellQueryBundle, query_for_cell

__all__ = ["CellModel", "CellQuery", "CellQueryBundle", "Domain", "ExportOptions",
           "ExportSummary", "Form", "ModelSet", "build_query", "export_benchmark",
           "load_models", "models_from_run", "query_for_cell"]
