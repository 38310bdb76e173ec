"""The ground floor of ``reach``: cell ids and records, the option dataclasses.

    cells          the ``cell_<k>`` codec and :class:`CellRecord` (stdlib only)
    options        the method's option dataclasses (∞ Hz steps, graph, baseline, control bounds)
    reach_options  the reach engine's options (time step, Taylor terms, zonotope order)
    verdicts       the closed outcome enums of a reach step and of a proof of U

Nothing here imports another ``reach`` package, so every layer may use it.
"""
from __future__ import annotations

__all__ = ["cells", "options", "reach_options", "verdicts"]
