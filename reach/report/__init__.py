"""Front ends of the comparison: the paper's table, its figures and an HTML report.

``table`` (P1/P2/time per run beside the paper), ``plots`` (PNG figures), ``html`` (one
self-contained page), ``bounds_check`` (sampling cross-check of stored control bounds) and
``cli_commands`` (the `reach table|plot|report|bounds-check` subcommands and `reach run --hz`).
"""
from __future__ import annotations

__all__ = ["table", "plots", "html", "bounds_check", "cli_commands"]
