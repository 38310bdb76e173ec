"""nncs: what composes the three programs (``reach``, ``vnngen``, ``checker``).

    main_job       `make run`: certify, export, check a sample, report, summary
    summary_diff   two runs' summaries compared field by field (wall-clock fields aside)
"""
from __future__ import annotations

__all__ = ["main_job", "summary_diff"]
