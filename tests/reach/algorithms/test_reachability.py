"""reach_step's contract: options, statuses, region stop, explosions as results, shapes."""
from __future__ import annotations

import dataclasses
from fractions import Fraction

import numpy as np
import pytest

from reach.engine.reach_step.reachability import ReachOptions, reach_step
from reach.base.verdicts import ReachStatus
from reach.sets.zonotope import Zonotope
from reach.systems.linear_controller import LinearControllerModel
from reach.systems.taxinet import TaxiNetPlant

PLANT = TaxiNetPlant()
BOX = np.array([[1.0, 1.15625], [5.0, 5.46875]])
MODEL = LinearControllerModel(np.array([-0.74, -0.44]), 0.0, (-1.0, 1.0))


def test_defaults_are_the_papers():
    o = ReachOptions()
    assert (o.step_s, o.taylor_terms, o.zonotope_order) == (0.01, 4, 50)
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.step_s = 0.1  # type: ignore[misc]


@pytest.mark.parametrize("field,value,allowed", [
    ("step_s", 0.0, "a number in (0, 10]"),
    ("step_s", "0.01", "a number in (0, 10]"),
    ("taylor_terms", 0, "an integer in [1, 20]"),
    ("taylor_terms", 2.5, "an integer in [1, 20]"),
    ("zonotope_order", 0, "an integer in [1, 1000]"),
    ("max_error_iterations", 0, "an integer in [1, 1000]"),
    ("error_margin", 0.0, "a number in (0, 10]"),
    ("max_radius", float("inf"), "a finite number > 0"),
])
def test_options_are_validated_with_a_uniform_message(field, value, allowed):
    with pytest.raises(ValueError) as e:
        ReachOptions(**{field: value})
    assert str(e.value) == f"ReachOptions.{field} must be {allowed}, got {value!r}"


def test_ok_result_shapes_and_nesting():
    res = reach_step(PLANT, MODEL, BOX, 1.0, ReachOptions())
    assert res.status is ReachStatus.OK and res.ok and res.first_exit_step is None
    assert res.n_steps == 100 and res.interval_boxes.shape == (100, 2, 2)
    assert isinstance(res.final_set, Zonotope) and res.final_set.order <= 50
    assert res.final_box.shape == (2, 2)
    # the first time-interval box holds the initial box, the last one the final box
    b0, bl = res.interval_boxes[0], res.interval_boxes[-1]
    assert np.all(b0[:, 0] <= BOX[:, 0]) and np.all(b0[:, 1] >= BOX[:, 1])
    assert np.all(bl[:, 0] <= res.final_box[:, 0]) and np.all(bl[:, 1] >= res.final_box[:, 1])
    # consecutive time-interval sets overlap (they share the set at the common time)
    lo = np.maximum(res.interval_boxes[:-1, :, 0], res.interval_boxes[1:, :, 0])
    hi = np.minimum(res.interval_boxes[:-1, :, 1], res.interval_boxes[1:, :, 1])
    assert np.all(lo <= hi)


def test_step_count_covers_the_horizon_exactly():
    res = reach_step(PLANT, MODEL, BOX, 0.013, ReachOptions())
    assert res.n_steps == 2 and res.step_s <= 0.01
    assert Fraction(res.step_s) * res.n_steps >= Fraction(0.013)


def test_region_exit_stops_at_the_first_set_outside():
    region = np.array([[0.0, 2.0], [4.0, 6.0]])   # θ grows past 6 deg within the step
    model = LinearControllerModel(np.array([0.0, 0.0]), 10.0, (-1.0, 1.0))
    res = reach_step(PLANT, model, BOX, 1.0, ReachOptions(), region=region)
    assert res.status is ReachStatus.LEFT_REGION and not res.ok
    k = res.first_exit_step
    assert k is not None and 0 < k < 100 and res.interval_boxes.shape[0] == k + 1
    inside = [np.all(b[:, 0] >= region[:, 0]) and np.all(b[:, 1] <= region[:, 1])
              for b in res.interval_boxes]
    assert all(inside[:-1]) and not inside[-1]
    assert res.final_set is None and res.final_box is None
    assert "leaves the region" in res.message


def test_region_that_holds_everything_gives_ok():
    res = reach_step(PLANT, MODEL, BOX, 1.0, ReachOptions(), region=np.array([[-50.0, 50.0],
                                                                              [-90.0, 90.0]]))
    assert res.status is ReachStatus.OK


def test_steering_near_the_pole_is_exploded_not_an_exception():
    model = LinearControllerModel(np.array([0.0, 0.0]), 86.0, (-5.0, 5.0))
    res = reach_step(PLANT, model, BOX, 1.0, ReachOptions())
    assert res.status is ReachStatus.EXPLODED and res.final_box is None
    assert res.message.startswith("step 0:")


def test_exploding_width_is_a_result():
    model = LinearControllerModel(np.array([0.0, 0.0]), 0.0, (-40.0, 40.0))
    res = reach_step(PLANT, model, BOX, 1.0, ReachOptions(max_radius=1.0))
    assert res.status is ReachStatus.EXPLODED and "wider than" in res.message


def test_coarser_settings_are_looser_but_still_valid():
    fine = reach_step(PLANT, MODEL, BOX, 1.0, ReachOptions())
    coarse = reach_step(PLANT, MODEL, BOX, 1.0, ReachOptions(zonotope_order=1, taylor_terms=2))
    assert coarse.status is ReachStatus.OK
    assert np.all(coarse.final_box[:, 0] <= fine.final_box[:, 0] + 1e-6)
    assert np.all(coarse.final_box[:, 1] >= fine.final_box[:, 1] - 1e-6)


def test_bad_arguments_are_rejected():
    with pytest.raises(ValueError, match="init_box"):
        reach_step(PLANT, MODEL, np.array([[1.0, 0.0], [0.0, 1.0]]), 1.0, ReachOptions())
    with pytest.raises(ValueError, match="slopes"):
        reach_step(PLANT, LinearControllerModel(np.zeros(3), 0.0, (0.0, 0.0)), BOX, 1.0,
                   ReachOptions())
    with pytest.raises(ValueError, match="horizon_s"):
        reach_step(PLANT, MODEL, BOX, 0.0, ReachOptions())
    with pytest.raises(ValueError, match="region"):
        reach_step(PLANT, MODEL, BOX, 1.0, ReachOptions(), region=np.zeros((3, 2)))


def test_linear_controller_model_validation_and_held_control():
    with pytest.raises(ValueError, match="lo <= hi"):
        LinearControllerModel(np.zeros(2), 0.0, (1.0, 0.0))
    with pytest.raises(ValueError, match="finite"):
        LinearControllerModel(np.zeros(2), float("nan"), (0.0, 1.0))
    with pytest.raises(ValueError, match="slope"):
        LinearControllerModel(np.array([np.inf, 0.0]), 0.0, (0.0, 1.0))
    m = LinearControllerModel.held(2, 3.0, 7.1)
    lo, hi = m.residual_bounds
    assert Fraction(m.intercept) + Fraction(lo) <= Fraction(3.0)
    assert Fraction(m.intercept) + Fraction(hi) >= Fraction(7.1)
    assert np.allclose(m.control(np.ones((3, 2)), 0.0), m.intercept)
