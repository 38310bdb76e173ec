"""Closed-loop system descriptions: grid, network contract, plants. Registry by name."""
from __future__ import annotations

from reach.systems.closed_loop import ClosedLoopSystem, NetworkContract, StateVar
from reach.systems.grid import Grid, parse_cell_id, parse_cell_spec
from reach.systems.plant import Plant
from reach.systems.registry import SYSTEMS
from reach.systems.single_pendulum import SinglePendulumPlant, single_pendulum
from reach.systems.taxinet import TaxiNetPlant, taxinet
from reach.systems.time_property import TimeWindowProperty

__all__ = ["ClosedLoopSystem", "NetworkContract", "Plant", "StateVar", "Grid", "parse_cell_id",
           "parse_cell_spec", "TaxiNetPlant", "taxinet", "SinglePendulumPlant", "single_pendulum",
           "TimeWindowProperty", "SYSTEMS"]
