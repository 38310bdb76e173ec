"""One writer per run folder: an advisory lock on ``RUN/reach.lock``.

Two processes appending to one store would each compute the same missing cells (twice the
work, and the second writer's rows replace the first's). :class:`RunLock` takes an exclusive
``flock`` on the folder's lock file for the life of a run; a second run on the folder is refused
with an :class:`InputError` naming the holder's pid. The kernel releases the lock when the holder
exits in any way (``kill -9`` included), so a killed run never leaves a stale lock behind.
"""
from __future__ import annotations

import fcntl
import os
from typing import Any

from checker.errors import InputError

__all__ = ["RunLock", "LOCK_FILE"]

LOCK_FILE = "reach.lock"


class RunLock:
    """``with RunLock(run_dir):`` holds the folder's lock; InputError if another process does."""

    def __init__(self, run_dir: str) -> None:
        self.path = os.path.join(run_dir, LOCK_FILE)
        self._fd: int | None = None

    def __enter__(self) -> "RunLock":
        os.makedirs(os.path.dirname(self.path) or ".", exist_ok=True)
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise InputError(f"this run folder is in use by another reach process (pid "
                             f"{holder})", file=self.path, fix="wait for it to finish, or give "
                             "another --out folder") from None
        os.ftruncate(fd, 0)
        os.write(fd, str(os.getpid()).encode())
        self._fd = fd
        return self

    def __exit__(self, *exc: Any) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None
