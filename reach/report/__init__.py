"""Front ends of the comparison: the paper's table, its figures and an HTML report.

``run_views`` (a run folder read for the report), ``table`` (P1/P2/time per run beside the
paper), ``plots`` (PNG figures of a loaded run), ``html`` (one self-contained page), ``gap``
(where the points of P1 go), ``bounds_check`` (sampling cross-check of stored control bounds),
``bounds_compare`` (two runs' bounds). Their flags are parsed in :mod:`reach.cli.report`.
"""
from __future__ import annotations

__all__ = ["bounds_check", "bounds_compare", "gap", "html", "plots", "run_views", "table"]
