"""The backward passes' products as one direct call of scipy's BLAS dgemm (:func:`_gemm`).

The function's address is looked up per process (:func:`_dgemm_address`) and passed in, never
stored with a kernel that could travel; the call goes through an intrinsic (:func:`_call_at`)
rather than a ctypes global, so that numba can cache the functions that call it.
"""
from __future__ import annotations

import functools

import numpy as np

from checker.crown_jit.jit import _nb, njit

__all__ = ["_call_at", "_dgemm_address", "_gemm"]

if _nb is not None:
    from llvmlite import ir as _ir
    from numba import types as _types
    from numba.core import cgutils as _cgutils
    from numba.extending import get_cython_function_address, intrinsic

    @intrinsic
    def _call_at(typingctx, address, args):
        """Call the C function at ``address`` (uint64) with ``args`` (13 uint64: the pointer
        arguments of a Fortran dgemm). An address passed in, not a ctypes global, so that
        numba can cache the functions that call it."""
        sig = _types.void(address, args)

        def codegen(context, builder, signature, llargs):
            fnty = _ir.FunctionType(_ir.VoidType(), [_ir.IntType(64)] * 13)
            fn = builder.inttoptr(llargs[0], fnty.as_pointer())
            builder.call(fn, _cgutils.unpack_tuple(builder, llargs[1], 13))
            return context.get_dummy_value()
        return sig, codegen


@functools.lru_cache(maxsize=1)
def _dgemm_address() -> np.uint64:
    """Where scipy's BLAS dgemm (the one numba's np.dot calls, see :func:`_gemm`) is in this
    process: looked up here, per process, never stored with a kernel that could travel."""
    return np.uint64(get_cython_function_address("scipy.linalg.cython_blas", "dgemm"))


@njit
def _gemm(x, y, out, m, k, n, blas):
    """out (m, n) = x (m, k) @ y (k, n), C-contiguous float64 at the addresses x, y, out:
    the very call numba's ``np.dot(x, y, out)`` makes for m, n > 1, to scipy's BLAS dgemm (C
    order read as Fortran order, so out^T = y^T x^T: dgemm('n', 'n', n, m, k, 1, y, n, x, k,
    0, out, n)), so the numbers are np.dot's; without the array views np.dot needs, which
    on these small products cost as much as the product. ``blas`` = (dgemm's address, int32
    (6,), [1.0, 0.0], b'n'): the function and its Fortran arguments' storage."""
    address, ints, ab, trans = blas
    ints[0], ints[1], ints[2], ints[3], ints[4], ints[5] = n, m, k, n, k, n
    pi, pab, pt = np.uint64(ints.ctypes.data), np.uint64(ab.ctypes.data), np.uint64(
        trans.ctypes.data)
    _call_at(address, (pt, pt, pi, pi + np.uint64(4), pi + np.uint64(8), pab, np.uint64(y),
                       pi + np.uint64(12), np.uint64(x), pi + np.uint64(16), pab + np.uint64(8),
                       np.uint64(out), pi + np.uint64(20)))
