"""Errors of the verifier, and the one error hierarchy of the whole project (reach and vnngen
import it from here: checker is the lowest package, so every CLI catches one class).

    NncsError                 base of everything this package raises on purpose
    ├── InputError            a user can cause it: unsupported ONNX operator, malformed VNN-LIB,
    │                         NaN weights, empty box, missing file. Carries file, place and a fix hint; the CLI prints
    │                         it as one line and exits 2.
    ├── SolverError           a numerical engine failed in a way the user cannot fix by input
    └── SoundnessViolation    a broken internal invariant (an "unsat" contradicted by a sample).
                              Never caught: it must stop the run with its traceback.

An operating-system failure while reading or writing (disk full, permission denied, a path that
is a file) is not a bug of ours either: :func:`os_error_input` turns it into the same one line
(file, what the system said, a fix), which every CLI prints with exit status 2 after its output
was left as it was (temp file then os.replace everywhere).

A timeout or an undecided query is a verdict (Verdict.TIMEOUT / UNKNOWN), not an exception.
"""
from __future__ import annotations

__all__ = ["NncsError", "InputError", "SolverError", "SoundnessViolation",
           "os_error_input", "token"]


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


_OS_FIXES = {
    28: "free disk space (or write elsewhere) and run the command again",      # ENOSPC
    27: "a file may not grow this large here (`ulimit -f`, or the file system's limit): "
        "raise the limit or write elsewhere",                                  # EFBIG
    122: "free space within your disk quota and run the command again",        # EDQUOT
    13: "check the permissions of the path, or write elsewhere",               # EACCES
    1: "check the permissions of the path, or write elsewhere",                # EPERM
    30: "the file system is read-only: write elsewhere",                       # EROFS
    20: "a part of the path is a file, not a folder: choose another path",     # ENOTDIR
    21: "the path is a folder where a file is needed: choose another path",    # EISDIR
    17: "the path already exists: remove it or choose another",                # EEXIST
    2: "check the path",                                                       # ENOENT
}


def os_error_input(exc: OSError, file: str | None = None) -> InputError:
    """The one-line InputError for an OSError (its file, the system's words, a fix)."""
    name = file or exc.filename
    what = exc.strerror or str(exc)[:80] or type(exc).__name__
    return InputError(what, file=None if name is None else str(name),
                      fix=_OS_FIXES.get(exc.errno or 0, "check the path and the disk"))


def token(text: object, limit: int = 24) -> str:
    """A piece of a user's file for a message: repr'd and cut to ``limit`` characters.

    Why: a message must say where and what, never copy a file's content to the terminal (a
    path in instances.csv may point at any file; a binary file is one long "token").
    """
    t = str(text)
    return repr(t if len(t) <= limit else t[:limit] + "...")
