"""Set representations of the reach engine: intervals and zonotopes (pure numpy, outward rounded)."""
from __future__ import annotations

from reach.sets.interval import Interval
from reach.sets.zonotope import Zonotope

__all__ = ["Interval", "Zonotope"]
