"""reach_step_batch computes the same sets as reach_step, cell by cell, and they are sound."""
from __future__ import annotations

import numpy as np
import pytest

from reach.engine.reach_step.reachability import ReachOptions, reach_step, reach_step_batch
from reach.base.verdicts import ReachStatus
from reach.systems.linear_controller import LinearControllerModel
from tests.reach.algorithms.test_reachability_soundness import (
    GRID, PLANT, check_trajectories, random_model, start_points, u_signals)


def _mixed_batch(seed: int, n: int):
    rng = np.random.default_rng(seed)
    boxes = [GRID.box(int(k)) for k in rng.choice(GRID.n_cells, n, replace=False)]
    models = [random_model(rng, b) for b in boxes]
    regions: list = [None] * n
    # a few cells with a tight region (LEFT_REGION), one near the pole of tan (EXPLODED)
    for i in range(0, n, 5):
        regions[i] = boxes[i] + np.array([[-0.05, 0.05], [-0.5, 0.5]])
    models[3] = LinearControllerModel(np.zeros(2), 86.0, (-5.0, 5.0))
    return boxes, models, regions


def test_batch_equals_one_cell_at_a_time():
    boxes, models, regions = _mixed_batch(0, 24)
    opts = ReachOptions()
    batch = reach_step_batch(PLANT, models, boxes, 1.0, opts, regions=regions)
    statuses = set()
    for b, m, reg, rb in zip(boxes, models, regions, batch):
        rs = reach_step(PLANT, m, b, 1.0, opts, region=reg)
        statuses.add(rs.status)
        assert rb.status is rs.status, (rs.message, rb.message)
        assert rb.first_exit_step == rs.first_exit_step
        assert rb.interval_boxes.shape == rs.interval_boxes.shape
        assert np.allclose(rb.interval_boxes, rs.interval_boxes, rtol=1e-9, atol=1e-9)
        if rs.ok:
            assert np.allclose(rb.final_box, rs.final_box, rtol=1e-9, atol=1e-9)
            assert rb.final_set.n_generators == rs.final_set.n_generators
        else:
            assert rb.final_box is None and rb.final_set is None
    assert statuses == {ReachStatus.OK, ReachStatus.LEFT_REGION, ReachStatus.EXPLODED}


def test_batch_sets_contain_simulations():
    rng = np.random.default_rng(4)
    boxes = [GRID.box(int(k)) for k in rng.choice(GRID.n_cells, 6, replace=False)]
    models = [random_model(rng, b) for b in boxes]
    results = reach_step_batch(PLANT, models, boxes, 1.0, ReachOptions())
    checked = 0
    for b, m, res in zip(boxes, models, results):
        if res.ok:
            check_trajectories(res, m, start_points(rng, b, 100), u_signals(rng, m, 100, 1000),
                               1e-3)
            checked += 1
    assert checked >= 4


def test_batch_arguments_are_checked():
    b = GRID.box(0)
    m = LinearControllerModel(np.zeros(2), 0.0, (-1.0, 1.0))
    assert reach_step_batch(PLANT, [], [], 1.0, ReachOptions()) == []
    with pytest.raises(ValueError, match="1 models, 2 boxes"):
        reach_step_batch(PLANT, [m], [b, b], 1.0, ReachOptions())
    with pytest.raises(ValueError, match="init_box"):
        reach_step_batch(PLANT, [m], [b[::-1, ::-1]], 1.0, ReachOptions())
