"""Pool workers end with the run that started them.

A run stopped by SIGTERM or SIGKILL (``kill PID``, a job scheduler, the OOM killer) cannot
tell its pool to stop; spawned workers would go on computing chunks nobody stores, on every
core, until they finish their queue. Linux can deliver a signal to a process when its parent
dies (``prctl(PR_SET_PDEATHSIG)``): each worker asks for SIGTERM at start. Elsewhere nothing
changes (the call is skipped). Resuming is unaffected: only whole chunks are ever stored.
"""
from __future__ import annotations

import ctypes
import multiprocessing as mp
import os
import signal
import sys

__all__ = ["exit_with_parent"]

_PR_SET_PDEATHSIG = 1


def exit_with_parent() -> bool:
    """In a multiprocessing child: receive SIGTERM when the parent dies; True where set.

    Does nothing in the main process (a run with --workers 1 calls the same initializer, and
    must outlive the shell that started it, e.g. under nohup)."""
    if mp.parent_process() is None or not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            return False
    except (OSError, AttributeError):
        return False
    # the parent may have died before the call: then nobody would send the signal
    if os.getppid() == 1:
        os._exit(1)
    return True
