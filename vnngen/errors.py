"""Errors of the benchmark exporter.

    NncsError                 base of everything this package raises on purpose
    ├── InputError            a user can cause it: a model file with a missing field, a cell
    │                         outside the grid, an ONNX graph the edit cannot handle, a
    │                         missing file. Carries file, place and a fix hint; the CLI prints
    │                         it as one line and exits 2.
    ├── SolverError           a numerical engine failed in a way the user cannot fix by input
    └── SoundnessViolation    a broken internal invariant (a sample outside a reach set, ...).
                              Never caught: it must stop the run with its traceback.

Expected numerical failure (a set that never fits γ) is a result, not an exception.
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
