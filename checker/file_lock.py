"""One writer per file: an advisory ``flock`` on a sidecar ``PATH.lock`` for the life of a run.

Why a sidecar: the guarded file is rewritten through a temp file and ``os.replace`` (a reader
never sees half of it), so its inode changes with every write and cannot carry the lock itself.
The kernel drops the lock when the holder exits in any way (``kill -9`` included), so a killed
run never leaves a stale lock; the small ``.lock`` file stays (removing it would race a second
run that opened it in between).
"""
from __future__ import annotations

import fcntl
import os
from typing import Any

from checker.errors import InputError, os_error_input

__all__ = ["FileLock"]


class FileLock:
    """``with FileLock(path, fix=...):`` holds ``lock_path`` (default ``path + '.lock'``);
    InputError (naming ``path``, the holder's pid and ``fix``) while another process holds it.
    ``holder`` names the kind of process the message blames."""

    def __init__(self, path: str, *, what: str, fix: str, lock_path: str | None = None,
                 holder: str = "another process") -> None:
        self.path, self.what, self.fix, self.holder = path, what, fix, holder
        self.lock_path = path + ".lock" if lock_path is None else lock_path
        self._fd: int | None = None

    def __enter__(self) -> "FileLock":
        try:
            os.makedirs(os.path.dirname(self.lock_path) or ".", exist_ok=True)
            fd = os.open(self.lock_path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise os_error_input(exc, self.path) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.read(fd, 64).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise InputError(f"{self.what} is in use by {self.holder} (pid {holder})",
                             file=self.path, fix=self.fix) from None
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
