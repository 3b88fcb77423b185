r"""BLAS ``dgemm`` called from compiled loops: ``C <- A B + C`` in place, no Python call per product.

The batch engines advance every column one step at a time: one small
product per step and car (``48 x 48`` by ``25`` columns in the Monte Carlo
lane groups), tens of thousands per run. Through SciPy's Python wrapper each
call costs a few microseconds of argument handling on top of the product;
numba's ``np.dot`` cannot accumulate into its output, so it needs a
temporary and an extra pass. Here SciPy's own BLAS routine
(``scipy.linalg.cython_blas.dgemm``, the one its wrapper and numba's
``np.dot`` call too) is called directly from the compiled loop.

The routine reaches the compiled functions as an argument (:data:`DGEMM`),
not as a global, so numba can cache them (a ctypes pointer in a global
would be compiled in as a constant and disable the cache).

Column-major (BLAS) view of the C-ordered arrays used here: a C-contiguous
``(R, n)`` array is the Fortran ``(n, R)`` matrix with leading dimension
``n``; so ``S[i + 1] += S[i] M^T`` on ``(R, n)`` rows is
``dgemm('N', 'N', n, R, n, 1, M_F, n, S_i, n, 1, S_{i+1}, n)`` with ``M_F``
``M`` in Fortran order (``M^T`` C-ordered).
"""
from __future__ import annotations

import ctypes

import numpy as np
from numba import njit
from numba.extending import get_cython_function_address

__all__ = ['DGEMM', 'GemmArgs', 'dgemm_update', 'recur']

#: SciPy's ``dgemm(transa, transb, m, n, k, alpha, a, lda, b, ldb, beta, c, ldc)``, every argument a pointer.
DGEMM = ctypes.CFUNCTYPE(None, *([ctypes.c_void_p] * 13))(
    get_cython_function_address('scipy.linalg.cython_blas', 'dgemm'))

#: Character codes of the transpose flags.
NO_TRANSPOSE, TRANSPOSE = ord('N'), ord('T')


class GemmArgs:
    """The by-reference scalars of :func:`dgemm_update`: ``flags`` (int8 'N', 'T'), ``ints`` (int32 x 6), ``ones``.

    The calls write ``ints``, so concurrent calls must not share a set: one per
    engine (the contact engine's cars) or per call (three small arrays).
    """

    def __init__(self) -> None:
        self.flags = np.array([NO_TRANSPOSE, TRANSPOSE], dtype=np.int8)
        self.ints = np.zeros(6, dtype=np.int32)
        self.ones = np.ones(2)       # alpha = beta = 1

    def tuple(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Return ``(flags, ints, ones)``, the trailing arguments of :func:`dgemm_update` and :func:`recur`."""
        return self.flags, self.ints, self.ones


@njit(cache=True, nogil=True)
def dgemm_update(fn, trans_b, m, n, k, a, lda, b, ldb, c, ldc, flags, ints, ones):  # pragma: no cover - compiled
    r"""``C <- A op(B) + C`` (column-major ``m x n``, ``A`` ``m x k`` untransposed), by pointers.

    Args:
        fn: :data:`DGEMM`.
        trans_b: 0: ``op(B) = B`` (``k x n``), 1: ``B^T`` (``B`` stored ``n x k``).
        m, n, k: the product's sizes.
        a, b, c: data addresses (``arr.ctypes.data``); lda, ldb, ldc: leading dimensions.
        flags, ints, ones: :meth:`GemmArgs.tuple`.
    """
    ints[0] = m
    ints[1] = n
    ints[2] = k
    ints[3] = lda
    ints[4] = ldb
    ints[5] = ldc
    p = ints.ctypes.data
    f = flags.ctypes.data
    one = ones.ctypes.data
    fn(f, f + trans_b, p, p + 4, p + 8, one, a, p + 12, b, p + 16, one + 8, c, p + 20)


@njit(cache=True, nogil=True)
def recur(fn, MT, S, i0, i1, flags, ints, ones):  # pragma: no cover - compiled
    r"""``S[i+1] += S[i] M^T`` for ``i = i0 .. i1-1`` in place (the rows pre-filled with the inputs).

    Args:
        fn: :data:`DGEMM`.
        MT: (n, n) ``M^T`` C-contiguous (``M`` in Fortran order, transposed: no copy).
        S: (rows, R, n) C-contiguous.
        i0, i1: the steps.
        flags, ints, ones: :meth:`GemmArgs.tuple`.
    """
    R, n = S.shape[1], S.shape[2]
    a = MT.ctypes.data
    for i in range(i0, i1):
        dgemm_update(fn, 0, n, R, n, a, n, S[i].ctypes.data, n, S[i + 1].ctypes.data, n, flags, ints, ones)
