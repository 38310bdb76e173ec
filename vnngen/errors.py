"""Errors of ``vnngen``: the project's one hierarchy, defined in :mod:`checker.errors`.

    NncsError                 base of everything the project raises on purpose
    ├── InputError            a user can cause it (file, place, fix); the CLIs print it as one
    │                         line and exit 2
    ├── SolverError           a numerical engine failed (not the user's input)
    └── SoundnessViolation    a broken internal invariant; never caught

It lives in ``checker`` because that is the lowest layer (checker imports nothing from reach
or vnngen), so every CLI catches one ``InputError`` whichever package raised it. Expected
numerical failure (a set that never fits γ, an undecided query) is a result, not an exception.
"""
from __future__ import annotations

from checker.errors import InputError, NncsError, SolverError, SoundnessViolation

__all__ = ["NncsError", "InputError", "SolverError", "SoundnessViolation"]
