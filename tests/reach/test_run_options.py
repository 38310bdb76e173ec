"""What enters a run's options hash: the control bounds' float32 safety factor."""
from __future__ import annotations

import numpy as np
import pytest

from checker.io.onnx_graph import load_network
from checker.options import VerifyOptions
from reach.base.options import FLOAT_SAFETY, ControlBoundsOptions
from reach.engine.bounds.control_bounds import network_bounder
from reach.base.options import options_hash, options_to_dict
from reach.engine.reach_step.reachability import ReachOptions
from tests.reach.baseline_helpers import write_random_mlp


def test_float_safety_is_an_option_and_old_runs_keep_their_hash():
    # stored runs were made with the verifier's factor read at run time: 4
    assert FLOAT_SAFETY == VerifyOptions().float_safety == ControlBoundsOptions().float_safety
    assert "float_safety" not in options_to_dict(ControlBoundsOptions())
    assert options_hash(ControlBoundsOptions()) == options_hash(
        ControlBoundsOptions(float_safety=4.0))
    other = ControlBoundsOptions(float_safety=6.0)
    assert options_to_dict(other)["float_safety"] == 6.0
    assert options_hash(other) != options_hash(ControlBoundsOptions())
    for bad in (0.5, float("nan"), "4"):
        with pytest.raises(ValueError, match="float_safety"):
            ControlBoundsOptions(float_safety=bad)


@pytest.mark.parametrize("engine", ["auto", "numpy"])
def test_the_factor_reaches_the_bounder(tmp_path, engine):
    net = load_network(str(write_random_mlp(tmp_path / "n.onnx", seed=3)))
    lo, hi = np.full((5, 4), -0.3), np.full((5, 4), 0.2)
    lo[:, 0] = np.linspace(-0.5, 0.1, 5)
    lo4, hi4 = network_bounder(net, engine, float_safety=4.0)(lo, hi)
    lo9, hi9 = network_bounder(net, engine, float_safety=9.0)(lo, hi)
    assert np.all(lo9 < lo4) and np.all(hi9 > hi4)      # a larger factor, wider bounds
    d4, d9 = network_bounder(net, engine)(lo, hi)
    assert np.array_equal(d4, lo4) and np.array_equal(d9, hi4)   # default = 4


def test_sequential_sampling_flags_keep_older_runs_hash():
    """sim_stop / regression_stop at 0 (the paper's sampling) are left out of the options, so
    every run stored before them resumes; any other value is part of the hash."""
    from dataclasses import replace

    from reach.base.options import GammaGrowth, PipelineOptions

    base = PipelineOptions(gamma_growth=GammaGrowth.ESCAPE)
    assert not {"sim_stop", "regression_stop"} & set(options_to_dict(base))
    # the main job's stage-1 hash before these options existed (make run, 32 x 32)
    assert options_hash("taxinet", [32, 32], "41270dcf4382ae1d0e5a53cfdedc0daaeb25fb4a148855bad"
                        "7000bd7eb92d188", base, ReachOptions()) == "670a90109a3a9ef4"
    for field in ("sim_stop", "regression_stop"):
        other = replace(base, **{field: 0.02})
        assert options_to_dict(other)[field] == 0.02
        assert options_hash(other) != options_hash(base)
    for bad in (-0.1, 1.0, float("nan")):
        with pytest.raises(ValueError, match="sim_stop"):
            PipelineOptions(sim_stop=bad)
