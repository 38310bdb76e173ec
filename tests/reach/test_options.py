"""Options: paper defaults, validation messages, hash stability."""
from __future__ import annotations

import importlib

import pytest

import reach
from reach.base.options import GraphOptions, PipelineOptions, SimMethod, options_hash


def test_paper_defaults():
    o = PipelineOptions()
    assert (o.n_sims, o.n_regression, o.bloat, o.bloat_growth, o.residual_scale) == \
        (300, 10000, 0.2, 1.5, 1.1)
    assert o.sim_time_s == 1.0 and o.sim_method is SimMethod.HEUN
    assert GraphOptions().p2_initial_box == ((-9.0, 9.0), (-10.0, 10.0))
    assert GraphOptions().p2_steps == 30


@pytest.mark.parametrize("field,value,rule", [
    ("n_sims", 2, "an int >= 4"), ("bloat_growth", 1.0, "> 1"), ("bloat", -0.1, "in [0, 100]"),
    ("residual_scale", 0.9, "in [1, 100]"), ("max_bloat_retries", -1, "an int in [0, 50]"),
    ("sim_step_s", 2.0, "in (0, sim_time_s]"), ("seed", -3, "an int >= 0"),
])
def test_validation_names_field_rule_and_value(field, value, rule):
    with pytest.raises(ValueError, match=rf"PipelineOptions\.{field} must be .*got {value}"):
        PipelineOptions(**{field: value})
    with pytest.raises(ValueError) as ei:
        PipelineOptions(**{field: value})
    assert rule in str(ei.value)


def test_unknown_option_fails():
    with pytest.raises(TypeError):
        PipelineOptions(n_simulations=3)  # type: ignore[call-arg]


def test_hash_changes_with_any_option_and_is_stable():
    a = options_hash("taxinet", PipelineOptions())
    assert a == options_hash("taxinet", PipelineOptions())
    assert a != options_hash("taxinet", PipelineOptions(seed=1))
    assert a != options_hash("taxinet", PipelineOptions(sim_method=SimMethod.RK4))


def test_all_exports_exist():
    for name in reach.__all__:
        importlib.import_module(f"reach.{name}")
    for mod in ("reach.base.options", "reach.store.run_store", "reach.passes.analysis", "reach.cli.main",
                "reach.engine.abstraction.simulate", "reach.engine.abstraction.linearize",
                "reach.engine.cell_step", "reach.graph.cell_graph",
                "reach.engine.abstraction.network_eval"):
        m = importlib.import_module(mod)
        for name in m.__all__:
            assert hasattr(m, name), f"{mod}.{name}"
