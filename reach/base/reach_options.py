"""Options of the one-step reachability (``reach_step``), apart from the engine.

The dataclass needs only the standard library, so ``reach run --help`` can list its fields as
flags without loading numpy and the engine; :mod:`reach.engine.reach_step.reachability` re-exports it.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

__all__ = ["ReachOptions"]


def _check(name: str, ok: bool, allowed: str, value: object) -> None:
    """Raise the uniform option error."""
    if not ok:
        raise ValueError(f"ReachOptions.{name} must be {allowed}, got {value!r}")


@dataclass(frozen=True)
class ReachOptions:
    """Method of the one-step reachability (paper defaults)."""

    step_s: float = field(default=0.01, metadata={"help": "time step r [s] (paper: 0.01)"})
    taylor_terms: int = field(default=4, metadata={"help": "Taylor terms η (paper: 4)"})
    zonotope_order: int = field(default=50, metadata={"help": "max zonotope order (paper: 50)"})
    max_error_iterations: int = field(
        default=20, metadata={"help": "tries to find an abstraction-error bound per step"})
    error_margin: float = field(
        default=0.1, metadata={"help": "relative margin of a new error guess over the bound"})
    max_radius: float = field(
        default=1e4, metadata={"help": "a set half-width beyond this is EXPLODED"})
    successors_from_set: bool = field(default=True, metadata={
        "omit_if": False,
        "help": "successors = the cells the final zonotope meets (exact in 2-D); false: the "
                "cells its box meets"})

    def __post_init__(self) -> None:
        _check("step_s", isinstance(self.step_s, (int, float)) and 0 < self.step_s <= 10,
               "a number in (0, 10]", self.step_s)
        _check("taylor_terms", isinstance(self.taylor_terms, int) and 1 <= self.taylor_terms <= 20,
               "an integer in [1, 20]", self.taylor_terms)
        _check("zonotope_order", isinstance(self.zonotope_order, int)
               and 1 <= self.zonotope_order <= 1000, "an integer in [1, 1000]",
               self.zonotope_order)
        _check("max_error_iterations", isinstance(self.max_error_iterations, int)
               and 1 <= self.max_error_iterations <= 1000, "an integer in [1, 1000]",
               self.max_error_iterations)
        _check("error_margin", isinstance(self.error_margin, (int, float))
               and 0 < self.error_margin <= 10, "a number in (0, 10]", self.error_margin)
        _check("max_radius", isinstance(self.max_radius, (int, float))
               and 0 < self.max_radius < math.inf, "a finite number > 0", self.max_radius)
