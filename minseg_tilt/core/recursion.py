"""
First-order vector recursions solved as one banded triangular system (LAPACK dtbtrs).

x(k) = m(k)·x(k−1) + c(k) with coefficients that depend on the data only is linear: the
whole series is the solution of a unit lower block-bidiagonal system, so a batch needs no
Python loop and gives the per-sample loop's numbers.
"""

import numpy as np
from scipy.linalg import lapack


def linear_recursion(m: np.ndarray, c: np.ndarray) -> np.ndarray:
    """
    Return x with x(0) = c(0), x(k) = m(k)·x(k−1) + c(k); m (N, n, n), c (N, n).

    The recursion is the unit lower block-bidiagonal system x(k) − m(k)·x(k−1) = c(k),
    solved by LAPACK's banded triangular solver (forward substitution, O(N·n²)).
    """
    count, n = c.shape
    if count == 0:
        return np.zeros((0, n))
    band = np.zeros((2 * n, count * n), order='F')
    # band[n + i − j, n·(k−1) + j] = −m(k)[i, j]; band's memory is a C array [k − 1, j, n + i − j]
    # whose entries [k − 1, j, n − j + i] are seen as [k − 1, j, i] through a skewed view
    rows = band.T.reshape(count, n, 2 * n)
    step_k, step_j, step_d = rows.strides
    skewed = np.lib.stride_tricks.as_strided(rows[:, 0, n:], shape=(count, n, n),
                                             strides=(step_k, step_j - step_d, step_d))
    np.negative(m[1:].transpose(0, 2, 1), out=skewed[:-1])
    x, info = lapack.dtbtrs(band, c.reshape(-1, 1), uplo='L', diag='U', overwrite_b=1)
    if info != 0:
        raise np.linalg.LinAlgError(f'dtbtrs failed with info={info}')
    return x.reshape(count, n)
