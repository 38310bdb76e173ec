"""The paper's 10 cells (``../shared/taxinet/paper_cells.json``) with the paper's own models and γ.

Agreement check against the paper's CORA runs: whenever ``reach_step`` says a time-interval set
leaves the paper's γ, a simulation of the abstract loop must leave γ too (so LEFT_REGION is a
property of the cell, not looseness of the engine); otherwise the result must be OK.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from reach.engine.reach_step.reachability import ReachOptions, reach_step
from reach.base.verdicts import ReachStatus
from reach.systems.linear_controller import LinearControllerModel
from reach.systems.taxinet import TaxiNetPlant, taxinet
from tests.conftest import SHARED

PAPER_CELLS = SHARED / "taxinet" / "paper_cells.json"


def _cells() -> list[tuple[str, dict]]:
    if not PAPER_CELLS.exists():
        return []
    return sorted(json.loads(PAPER_CELLS.read_text()).items())


def _simulation_leaves(plant, model, box, gamma) -> bool:
    """Euler (1 ms) from the corners under constant extreme u: does any state leave γ?"""
    x0 = np.array([[p, q] for p in box[0] for q in box[1]])
    for u in model.residual_bounds:
        x = x0.copy()
        for _ in range(1000):
            x = x + 1e-3 * plant.f(x, model.control(x, u))
            if np.any(x < gamma[:, 0]) or np.any(x > gamma[:, 1]):
                return True
    return False


@pytest.mark.shared
@pytest.mark.skipif(not PAPER_CELLS.exists(), reason="../shared/taxinet/paper_cells.json absent")
@pytest.mark.parametrize("key,cell", _cells() or [("none", {})])
def test_paper_cells_leave_gamma_only_when_trajectories_do(key, cell):
    grid, plant = taxinet().grid, TaxiNetPlant()
    box = grid.box(grid.flat_of((cell["p_index"], cell["theta_index"])))
    model = LinearControllerModel(np.array(cell["slope_deg_per_m_and_deg_per_deg"]),
                                  cell["intercept_deg"], tuple(cell["U_deg"]))
    gamma = np.array([cell["gamma_p_m"], cell["gamma_theta_deg"]])
    res = reach_step(plant, model, box, 1.0, ReachOptions(), region=gamma)
    if res.status is ReachStatus.LEFT_REGION:
        assert _simulation_leaves(plant, model, box, gamma), res.message
    else:
        assert res.status is ReachStatus.OK, res.message
        assert not _simulation_leaves(plant, model, box, gamma)
