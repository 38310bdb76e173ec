"""VerifyOptions validates every field with a message naming it."""
from __future__ import annotations

import pytest

from checker.errors import InputError
from checker.options import VerifyOptions


def test_defaults_are_valid_and_documented():
    opts = VerifyOptions()
    assert opts.device == "cpu" and opts.timeout_s > 0
    assert set(VerifyOptions.help_texts()) >= {"timeout_s", "milp_depth", "float_safety"}


@pytest.mark.parametrize("kw, name", [
    ({"timeout_s": 0}, "timeout_s"), ({"device": "tpu"}, "device"),
    ({"bab_batch": 0}, "bab_batch"), ({"pgd_restarts": 0}, "pgd_restarts"),
    ({"float_safety": 0.5}, "float_safety"), ({"milp_time_limit_s": -1}, "milp_time_limit_s"),
    ({"seed": 1.5}, "seed"), ({"alpha_steps": True}, "alpha_steps"),
    ({"split_score": "best"}, "split_score"),
])
def test_bad_values_name_the_option(kw, name):
    with pytest.raises(InputError, match=f"option {name} must be"):
        VerifyOptions(**kw)


def test_unknown_option_fails():
    with pytest.raises(TypeError):
        VerifyOptions(no_such_option=1)
