"""The one error boundary of the project's programs (``reach``, ``checker``, ``vnngen``,
``python -m vnngen.submission``): what a handled failure looks like to the user.

    InputError          bad input (file, place, fix)          one line, exit 2
    SolverError         an engine failed, not the input       one line, exit 1
    BrokenPipeError     the reader (``| head``) left          silent, exit 0
    OSError             disk full, permission denied          one line (the system's words), 2
    KeyboardInterrupt   Ctrl-C                                 one line, exit 130 (128 + SIGINT)

Anything else is a bug of ours and keeps its traceback (``SoundnessViolation`` above all). The
outputs a failure leaves are the programs' own business: each writes to a temp file and
renames, so there is nothing to clean up here.
"""
from __future__ import annotations

import os
import sys
from collections.abc import Callable

from checker.errors import InputError, SolverError, os_error_input

__all__ = ["run_cli"]


def run_cli(prog: str, command: Callable[[], int], interrupted: str = "interrupted") -> int:
    """Exit status of ``command()``, its handled failures turned into one line on stderr
    (``prog: error: ...``); ``interrupted`` is what Ctrl-C prints after ``prog: ``."""
    try:
        return command()
    except InputError as exc:
        print(f"{prog}: error: {exc.one_line()}", file=sys.stderr)
        return 2
    except SolverError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:
        # keep Python from printing a second traceback when it flushes stdout at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        print(f"{prog}: error: {os_error_input(exc).one_line()}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: {interrupted}", file=sys.stderr)
        return 130
