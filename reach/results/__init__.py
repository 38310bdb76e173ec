"""What a run's store says, read only.

    summary     cells done, P1 and P2 on the sampled graph and on the verified one
    certified   each cell's certified status and its reason if not
    property    the time-window property's answer on a run (proven, violated, unknown)
    sampled_data  certified P1/P2 against the sampling period (one row per stored H, D)
"""
from __future__ import annotations

__all__ = ["certified", "property", "sampled_data", "summary"]
