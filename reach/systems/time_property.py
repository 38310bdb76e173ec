"""A time-window property of a closed loop: from an initial box, one state stays in [low, high]
for every t in [t_start_s, t_end_s] (the ARCH-COMP AINNCS form "x_i ∈ [a, b] for t0 ≤ t ≤ t1").

Data only (the check is ``reach.graph.time_property``, the falsifier
``reach.graph.falsify``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["TimeWindowProperty"]


@dataclass(frozen=True)
class TimeWindowProperty:
    """``state_index`` ∈ [low, high] for t ∈ [t_start_s, t_end_s], from ``initial_box``."""

    name: str
    initial_box: tuple[tuple[float, float], ...]
    state_index: int
    low: float
    high: float
    t_start_s: float
    t_end_s: float
    description: str = ""

    def __post_init__(self) -> None:
        if not all(len(b) == 2 and b[0] <= b[1] for b in self.initial_box):
            raise ValueError(f"TimeWindowProperty.initial_box must be (low, high) pairs with "
                             f"low <= high, got {self.initial_box!r}")
        if not 0 <= self.state_index < len(self.initial_box):
            raise ValueError(f"TimeWindowProperty.state_index must be in [0, "
                             f"{len(self.initial_box)}), got {self.state_index!r}")
        if not (self.low <= self.high and 0 <= self.t_start_s <= self.t_end_s < math.inf):
            raise ValueError("TimeWindowProperty: need low <= high and 0 <= t_start_s <= "
                             f"t_end_s < inf, got {self!r}")

    def margin(self, value_lo: float, value_hi: float) -> float:
        """Signed distance of a range to violation: > 0 inside with room, < 0 outside."""
        return min(value_lo - self.low, self.high - value_hi)

    def to_dict(self) -> dict:
        """Plain JSON."""
        return {"name": self.name, "description": self.description,
                "initial_box": [list(b) for b in self.initial_box],
                "state_index": self.state_index, "bounds": [self.low, self.high],
                "window_s": [self.t_start_s, self.t_end_s]}
