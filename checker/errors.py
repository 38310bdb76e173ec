"""Errors of the verifier, and the one error hierarchy of the whole project (reach.errors and
vnngen.errors re-export it).

    NncsError                 base of everything this package raises on purpose
    ├── InputError            a user can cause it: unsupported ONNX operator, malformed VNN-LIB,
    │                         NaN weights, empty box, missing file. Carries file, place and a fix hint; the CLI prints
    │                         it as one line and exits 2.
    ├── SolverError           a numerical engine failed in a way the user cannot fix by input
    └── SoundnessViolation    a broken internal invariant (an "unsat" contradicted by a sample).
                              Never caught: it must stop the run with its traceback.

A timeout or an undecided query is a verdict (Verdict.TIMEOUT / UNKNOWN), not an exception.
"""
from __future__ import annotations

__all__ = ["NncsError", "InputError", "SolverError", "SoundnessViolation"]


class NncsError(Exception):
    """Base class of the pipeline's deliberate errors."""


class InputError(NncsError):
    """A problem with what the user gave us; printed as one line."""

    def __init__(self, message: str, *, file: str | None = None, where: str | None = None,
                 fix: str | None = None) -> None:
        self.message, self.file, self.where, self.fix = message, file, where, fix
        super().__init__(self.one_line())

    def one_line(self) -> str:
        """`file:where: message (fix: ...)`, the form every CLI prints."""
        head = ":".join(x for x in (self.file, self.where) if x)
        text = f"{head}: {self.message}" if head else self.message
        return f"{text} (fix: {self.fix})" if self.fix else text


class SolverError(NncsError):
    """A numerical engine failed (not the user's input)."""


class SoundnessViolation(AssertionError):
    """An internal soundness invariant is broken. Never caught."""
