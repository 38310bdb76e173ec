"""numba for the kernels of this package, and a cache key that covers all of its files.

Every compiled function here is ``@njit``: nopython, no GIL, cached on disk (``__pycache__``).
Why the key is widened: numba keys a cached function on its own source file only, so the
machine code of :func:`checker.crown_jit.box._one_box`, which calls the kernels of the other
files (numba links them into it), would outlive a change to any of them. :class:`PackageCache` adds :data:`SOURCES`, the
digest of every file of the package, to each kernel's key: a change to any file recompiles
every kernel on its next call, and unchanged files keep hitting the cache in every process.

Without numba (an optional dependency) ``njit`` is the identity and nothing compiled is
called: :func:`checker.crown_jit.available` is False.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

__all__ = ["SOURCES", "sources_digest", "njit", "vec", "ivec", "mat", "List"]


def sources_digest(folder: Path) -> str:
    """sha256 over the names and bytes of the ``.py`` files of ``folder``, in name order."""
    h = hashlib.sha256()
    for path in sorted(folder.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()


SOURCES = sources_digest(Path(__file__).resolve().parent)

try:
    import numba as _nb
    from numba import types as _types
    from numba.core.caching import FunctionCache
    from numba.typed import List
except ImportError:                      # available() is then False and nothing below is called
    _nb = None

if _nb is not None:
    class PackageCache(FunctionCache):
        """numba's per-function disk cache, its index key extended by :data:`SOURCES`."""

        def _index_key(self, sig, codegen):
            return super()._index_key(sig, codegen) + (SOURCES,)

    def njit(f):
        """``numba.njit(nogil=True)`` cached with :class:`PackageCache` (what
        ``cache=True`` does, with the package's key)."""
        dispatcher = _nb.njit(nogil=True)(f)
        dispatcher._cache = PackageCache(dispatcher.py_func)
        return dispatcher

    vec, ivec = _types.float64[::1], _types.intp[::1]
    mat = _types.float64[:, ::1]
else:                                    # pragma: no cover
    PackageCache = None
    List = None

    def njit(f):
        return f
    vec = ivec = mat = None
