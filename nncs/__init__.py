"""nncs: what composes the three programs (``reach``, ``vnngen``, ``checker``).

    main_job   `make run`: certify, export, check a sample, report, summary
"""
from __future__ import annotations

__all__ = ["main_job"]
