"""What a run's store says, read only.

    summary     cells done, P1 and P2 on the sampled graph and on the verified one
    certified   each cell's certified status and its reason if not
    property    the time-window property's answer on a run (proven, violated, unknown)
"""
from __future__ import annotations

__all__ = ["certified", "property", "summary"]
