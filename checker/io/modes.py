"""The mode a new file or folder gets from the umask, for the ones made through ``tempfile``.

Why: outputs are written to a temp file or folder and renamed into place (a reader never sees
half of one), and ``tempfile.mkstemp`` / ``mkdtemp`` create them 0600 / 0700 whatever the
umask. A benchmark folder, a report or a result file is meant to be read by others (the
organisers' harness, a colleague), so it gets the mode ``open`` / ``mkdir`` would have given it.
"""
from __future__ import annotations

import os

__all__ = ["umask_mode"]


def _umask() -> int:
    mask = os.umask(0)       # the only way to read it; set back at once (single-threaded here)
    os.umask(mask)
    return mask


def umask_mode(path: str | int, folder: bool = False) -> None:
    """Give ``path`` (or an open file descriptor) the mode a new file (0666) or folder (0777)
    gets under the current umask."""
    mode = (0o777 if folder else 0o666) & ~_umask()
    if isinstance(path, int):
        os.fchmod(path, mode)
    else:
        os.chmod(path, mode)
