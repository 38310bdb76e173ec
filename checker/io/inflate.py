"""A gzipped input is inflated against the time budget and a size cap before it is read.

Why: the readers (``read_vnnlib``, the ONNX loader) read a ``.gz`` whole into memory, and a
gzip bomb (kilobytes that inflate to gigabytes) would so fill the memory and spend minutes
before the instance's timeout is looked at. :func:`inflate_within` streams the file once,
holding one chunk at a time: it says whether the file inflates before ``deadline`` (else the
caller answers ``timeout``, as for any instance that needs more than its budget) and refuses
in one line a file larger than any input this checker can read (protobuf parses at most 2 GiB;
a VNN-LIB text of that size would not be parsed within any budget either).
"""
from __future__ import annotations

import gzip
import os
import time
import zlib

from checker.errors import InputError, os_error_input

__all__ = ["MAX_INFLATED_BYTES", "inflate_within"]

MAX_INFLATED_BYTES = 2 ** 31 - 1
_CHUNK = 1 << 24
_INFLATED: set[tuple] = set()        # file versions known to inflate within their cap


def inflate_within(path: str, deadline: float, limit: int | None = None) -> bool:
    """True when ``path`` (a ``.gz``) inflates completely before ``deadline``
    (``time.monotonic()``); False when the deadline came first. InputError past ``limit``
    bytes (default :data:`MAX_INFLATED_BYTES`); a file that is not gzip is left to its reader
    (whose one line says so)."""
    limit = MAX_INFLATED_BYTES if limit is None else limit
    try:
        st = os.stat(path)
        version = (os.path.realpath(path), st.st_mtime_ns, st.st_size, limit)
    except OSError:
        version = None
    if version in _INFLATED:         # a batch lists one network for many properties
        return True
    total = 0
    try:
        with gzip.open(path, "rb") as fh:
            while chunk := fh.read(_CHUNK):
                total += len(chunk)
                if total > limit:
                    raise InputError(f"inflates to more than {limit} bytes (a gzip bomb?)",
                                     file=path, fix="give the uncompressed file, or a gzip of "
                                     "a network or property of a sensible size")
                if time.monotonic() > deadline:
                    return False
    except (gzip.BadGzipFile, EOFError, zlib.error):
        return True                  # not gzip: the reader's own one-line error
    except OSError as exc:
        if exc.errno:
            raise os_error_input(exc, path) from None
        return True
    if version is not None:
        _INFLATED.add(version)
    return True
