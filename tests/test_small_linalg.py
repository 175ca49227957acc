"""The kernels' products (tedhr_fmu.small_linalg): sums in index order, the same compiled and interpreted."""

from __future__ import annotations

import numpy as np

from tedhr_fmu import small_linalg as sl


def _plain(f):
    return getattr(f, "py_func", f)  # the Python source of a compiled function (TEDHR_JIT=0's kernel)


def test_products_are_the_index_order_sums_compiled_and_interpreted():
    rng = np.random.default_rng(7)
    for m, n in ((3, 3), (6, 6), (6, 12)):
        A, x, y = rng.normal(size=(m, n)), rng.normal(size=n), rng.normal(size=m)
        want = np.array([sum((A[i, j] * x[j] for j in range(n)), 0.0) for i in range(m)])  # left to right
        want_t = np.array([sum((A[j, i] * y[j] for j in range(m)), 0.0) for i in range(n)])
        for matvec, rmatvec, dot in ((sl.matvec_into, sl.rmatvec_into, sl.dot),
                                     (_plain(sl.matvec_into), _plain(sl.rmatvec_into), _plain(sl.dot))):
            out, out_t = np.empty(m), np.empty(n)
            matvec(A, x, out)
            rmatvec(A, y, out_t)
            assert np.array_equal(out, want) and np.array_equal(out_t, want_t)
            assert dot(x, x) == sum((v * v for v in x), 0.0)
        np.testing.assert_allclose(want, A @ x, rtol=1e-13, atol=1e-13)  # numpy's BLAS, to rounding
        np.testing.assert_allclose(want_t, A.T @ y, rtol=1e-13, atol=1e-13)


def test_a_zero_sum_is_positive_zero():
    out = np.empty(1)
    sl.matvec_into(np.array([[-0.0]]), np.array([1.0]), out)
    assert out[0] == 0.0 and not np.signbit(out[0])  # 0.0 + (-0.0) = +0.0: the sum starts from +0.0
