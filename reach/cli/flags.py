"""The one flag generator of ``reach``: option dataclasses become flags, flags become options.

Every method option of every command is a field of a frozen option dataclass (the paper's
value as its default, validated in ``__post_init__``); its ``--flag`` and its help come from
the field's ``metadata``, so a new option is one field and nothing here:

    ``help``     the flag's help text; " (default X)" is added unless the text names its own
    ``flag``     the flag's name when it is not ``--<prefix><field>`` (e.g. ``--cb-tolerance``)
    ``type``     the value's type when the default does not say it (a default of None)
    ``switch``   a bool set by its flag alone (``--no-checker``: the default's opposite)

:func:`add_option_flags` registers the flags of one dataclass on a parser (or argument group);
:func:`options_from_flags` builds the dataclass from the flags that were given, over the
field defaults (or ``defaults``). A value the dataclass refuses is a one-line ``InputError``.
"""
from __future__ import annotations

import argparse
from dataclasses import MISSING, Field, fields
from enum import Enum
from typing import Any

from checker.errors import InputError

__all__ = ["add_option_flags", "flag_of", "options_from_flags", "parse_bool"]


def parse_bool(text: str) -> bool:
    """true/false, yes/no, 1/0 (any case); anything else is a usage error, never a silent no."""
    t = text.strip().lower()
    if t in ("1", "true", "yes"):
        return True
    if t in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {text!r}")


def flag_of(f: Field, prefix: str = "") -> str:
    """The ``--flag`` of option field ``f`` (``--reach-step-s``, not ``--reach_step-s``)."""
    return f.metadata.get("flag") or "--" + (prefix + f.name).replace("_", "-")


def _with_default(text: str, default: Any, switch: bool = False) -> str:
    """The help text, its default added unless it names one (or is a switch's)."""
    if "(default" in text or default is MISSING or switch:
        return text
    shown = default.value if isinstance(default, Enum) else default
    return f"{text} (default {shown})"


def _wanted(f: Field, flagged_only: bool) -> bool:
    return "flag" in f.metadata if flagged_only else True


def add_option_flags(group: Any, cls: type, prefix: str = "", skip: frozenset[str] = frozenset(),
                     flagged_only: bool = False) -> None:
    """One flag per field of ``cls`` (``flagged_only``: only the fields whose metadata names a
    flag), each with dest ``<prefix><field>`` and default None (None: not given)."""
    for f in fields(cls):
        if f.name in skip or not _wanted(f, flagged_only):
            continue
        default = f.default
        text = _with_default(f.metadata.get("help", ""), default,
                             f.metadata.get("switch", False))
        flag, dest = flag_of(f, prefix), prefix + f.name
        if f.metadata.get("switch"):
            group.add_argument(flag, dest=dest, action="store_const", const=not default,
                               default=None, help=text)
            continue
        metavar = flag.lstrip("-").replace("-", "_").upper()     # the flag's, not the field's
        if isinstance(default, Enum):
            group.add_argument(flag, dest=dest, default=None,
                               choices=[m.value for m in type(default)], help=text)
        elif isinstance(default, bool):
            group.add_argument(flag, dest=dest, default=None, type=parse_bool, help=text,
                               metavar=metavar)
        elif isinstance(default, (int, float, str)) or "type" in f.metadata:
            kind = f.metadata.get("type") or type(default)
            group.add_argument(flag, dest=dest, default=None, type=kind, help=text,
                               metavar=metavar)
        # any other field (a tuple, a factory default) is set by a config, not by a flag


def options_from_flags(cls: type, args: argparse.Namespace, prefix: str = "",
                       defaults: dict | None = None, flagged_only: bool = False,
                       fix: str = "see `reach run --help`") -> Any:
    """``cls`` from the flags that were given (over ``defaults``, else the field defaults); a
    value it refuses (ValueError) is an InputError naming the options."""
    values = dict(defaults or {})
    for f in fields(cls):
        if not _wanted(f, flagged_only):
            continue
        v = getattr(args, prefix + f.name, None)
        if v is not None:
            values[f.name] = type(f.default)(v) if isinstance(f.default, Enum) else v
    try:
        return cls(**values)
    except ValueError as exc:
        raise InputError(str(exc), where="options", fix=fix) from None
