"""The one file digest of the project: sha256 over a file's bytes.

A run records the sha256 of its network file, a benchmark folder and a calibration record it
too, and each check "is this still the same network?" compares against it; one function, so
every record and every check hashes the same bytes the same way (read in 1 MiB blocks: a
network file may be large). Here in the lowest layer, so checker, reach and vnngen share it.
"""
from __future__ import annotations

import hashlib

__all__ = ["file_sha256"]


def file_sha256(path: str) -> str:
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
