"""Dot and matrix-vector products of the kernels' small arrays (3, 6 and 12 long), as plain loops.

Why not ``np.dot``: inside numba, ``np.dot`` calls the BLAS that scipy ships (numba looks its
functions up in ``scipy.linalg.cython_blas``, importing all of scipy's linear algebra), so a process
whose numba is loaded without BLAS (a campaign worker: orchestrator/worker.py ``numba_without_blas``,
13-15 MB less per worker, benchmarks/bench_workers.py) could not run it; and OpenBLAS picks its
kernel for the CPU it runs on: another CPU, or another OpenBLAS, may fuse the multiply-adds or sum in
another order, and round differently. A plain loop is the same operations in the same order on every
machine (numba contracts nothing into fused multiply-adds without ``fastmath``), and for 3 to 12
terms it is faster than a call into BLAS.

The order is fixed: ``s = 0.0``, then ``s += a[i] * b[i]`` for i = 0, 1, ...; the same in plain
Python (``TEDHR_JIT=0``), so the compiled and the interpreted kernels agree bit for bit.
"""

from __future__ import annotations

import numpy as np

from ._jit import jit


@jit
def dot(a: np.ndarray, b: np.ndarray) -> float:
    """sum_i a_i b_i, in index order."""
    s = 0.0
    for i in range(a.shape[0]):
        s += a[i] * b[i]
    return s


@jit
def matvec_into(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = A x (A (m, n), x (n,), out (m,) not aliasing x), each row summed in index order."""
    for i in range(A.shape[0]):
        s = 0.0
        for j in range(A.shape[1]):
            s += A[i, j] * x[j]
        out[i] = s


@jit
def rmatvec_into(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out = A^T x (A (m, n), x (m,), out (n,) not aliasing x), each column summed in index order.

    Its own loop, not :func:`matvec_into` of ``A.T``: in compiled code a transposed view is a new array
    with a reference count, and HC's step takes six of these products (its C step 0.85-0.96 us with
    the view, 0.64-0.74 us with this loop; benchmarks/bench_kernels.py, alternated)."""
    for i in range(A.shape[1]):
        s = 0.0
        for j in range(A.shape[0]):
            s += A[j, i] * x[j]
        out[i] = s


__all__ = ["dot", "matvec_into", "rmatvec_into"]
