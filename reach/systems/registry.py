"""The registered systems by name, and the one way to build one on a grid of cells.

A new system adds one line to :data:`SYSTEMS` (name -> factory(cells)) and nothing in the
pipeline; an unknown name is a one-line error naming the registered ones.
"""
from __future__ import annotations

from checker.errors import InputError
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.single_pendulum import single_pendulum
from reach.systems.taxinet import taxinet

__all__ = ["SYSTEMS", "build_system"]

# name -> factory(cells) ; a new system adds one line here and nothing in the pipeline.
SYSTEMS = {"taxinet": taxinet, "single_pendulum": single_pendulum}


def build_system(name: str, grid_shape: tuple[int, ...]) -> ClosedLoopSystem:
    """The registered system ``name`` on a grid of ``grid_shape`` cells."""
    if name not in SYSTEMS:
        raise InputError(f"unknown system {name!r}", where="--system",
                         fix="one of " + ", ".join(sorted(SYSTEMS)))
    return SYSTEMS[name](tuple(grid_shape))
