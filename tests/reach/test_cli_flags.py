"""The one flag generator: option dataclass fields become flags, flags become options."""
from __future__ import annotations

import argparse
from dataclasses import dataclass, field

import pytest

from checker.errors import InputError
from reach.base.options import ControlBoundsOptions
from reach.certify import CertifyOptions
from reach.cli.flags import add_option_flags, options_from_flags


@dataclass(frozen=True)
class _Opts:
    steps: int = field(default=4, metadata={"help": "steps"})
    rate: float = field(default=0.5, metadata={"flag": "--the-rate", "help": "a rate"})
    limit: int | None = field(default=None, metadata={"type": int, "help": "a limit"})
    fast: bool = field(default=True, metadata={"flag": "--slow", "switch": True,
                                               "help": "slow down"})

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError(f"_Opts.steps must be >= 1, got {self.steps}")


def _parse(argv: list[str], prefix: str = "") -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_option_flags(p, _Opts, prefix=prefix)
    return p.parse_args(argv)


def test_fields_become_flags_and_flags_options():
    assert options_from_flags(_Opts, _parse([])) == _Opts()
    got = options_from_flags(_Opts, _parse(["--steps", "7", "--the-rate", "2", "--limit", "3",
                                            "--slow"]))
    assert got == _Opts(steps=7, rate=2.0, limit=3, fast=False)
    assert options_from_flags(_Opts, _parse(["--x-steps", "2"], "x_"), "x_").steps == 2


def test_help_names_the_default_and_a_bad_value_is_one_line():
    p = argparse.ArgumentParser()
    add_option_flags(p, _Opts)
    text = p.format_help()
    assert "steps (default 4)" in text and "a rate (default 0.5)" in text
    assert "slow down" in text and "(default True)" not in text
    with pytest.raises(InputError, match="steps must be >= 1"):
        options_from_flags(_Opts, _parse(["--steps", "0"]))


def test_the_commands_flags_come_from_their_option_fields():
    # every option field of `reach certify` and every control-bound field with a flag
    p = argparse.ArgumentParser()
    add_option_flags(p, CertifyOptions)
    add_option_flags(p, ControlBoundsOptions, prefix="cb_", flagged_only=True)
    flags = {a for action in p._actions for a in action.option_strings}
    assert {"--no-checker", "--refine-margin", "--checker-timeout", "--gamma-retries",
            "--cb-tolerance", "--cb-max-boxes", "--cb-float-safety"} <= flags
    args = p.parse_args(["--no-checker", "--refine-margin", "0.3", "--cb-tolerance", "0.1"])
    assert options_from_flags(CertifyOptions, args) == CertifyOptions(checker=False,
                                                                      refine_margin_deg=0.3)
    assert options_from_flags(ControlBoundsOptions, args, "cb_",
                              flagged_only=True).tolerance_deg == 0.1
