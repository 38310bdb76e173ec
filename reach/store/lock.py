"""One writer per run folder: an advisory lock on ``RUN/reach.lock``.

Two processes appending to one store would each compute the same missing cells (twice the
work, and the second writer's rows replace the first's). :class:`RunLock` takes an exclusive
``flock`` on the folder's lock file for the life of a run; a second run on the folder is refused
with an :class:`InputError` naming the holder's pid. The kernel releases the lock when the holder
exits in any way (``kill -9`` included), so a killed run never leaves a stale lock behind.
"""
from __future__ import annotations

import os

from checker.file_lock import FileLock

__all__ = ["RunLock", "LOCK_FILE"]

LOCK_FILE = "reach.lock"


class RunLock(FileLock):
    """``with RunLock(run_dir):`` holds the folder's lock; InputError if another process does."""

    def __init__(self, run_dir: str) -> None:
        path = os.path.join(run_dir, LOCK_FILE)
        super().__init__(path, what="this run folder", lock_path=path,
                         holder="another reach process",
                         fix="wait for it to finish, or give another --out folder")
