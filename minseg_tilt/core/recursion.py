"""
First-order vector recursions solved as banded triangular systems (LAPACK dtbtrs).

x(k) = m(k)·x(k−1) + c(k) with coefficients that depend on the data only is linear: the
whole series is the solution of a unit lower block-bidiagonal system, so a batch needs no
Python loop and gives the per-sample loop's numbers. The system is solved in chunks of
CHUNK samples that share one band buffer small enough to stay in the processor's cache;
each chunk starts from the last state of the one before as its first unknown, so the
chunks give the same numbers as one solve of the whole series.
"""

import numpy as np
from scipy.linalg import lapack

CHUNK = 4096  # samples per banded solve


def _skewed_blocks(band: np.ndarray, n: int) -> np.ndarray:
    """
    Return a (L, n, n) view of band whose [k, i, j] is band[n + i − j, n·k + j].

    Block column k of the system holds −m(k + 1) below its identity block: the entry
    (n·(k + 1) + i, n·k + j) sits in band row n + i − j. Band's memory is a C array
    [k, j, n + i − j], seen as [k, i, j] through skewed strides.
    """
    rows = band.T.reshape(-1, n, 2 * n)
    step_k, step_j, step_d = rows.strides
    return np.lib.stride_tricks.as_strided(rows[:, 0, n:], shape=(len(rows), n, n),
                                           strides=(step_k, step_d, step_j - step_d))


def _solve(band: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Return the solution of the unit lower banded system band·x = rhs (rhs is overwritten)."""
    x, info = lapack.dtbtrs(band, rhs, uplo='L', diag='U', overwrite_b=1)
    if info != 0:
        raise np.linalg.LinAlgError(f'dtbtrs failed with info={info}')
    return x


def linear_recursion(m: np.ndarray, c: np.ndarray,
                     initial: np.ndarray | None = None) -> np.ndarray:
    """
    Return x with x(k) = m(k)·x(k−1) + c(k); m (N, n, n), c (N, n), x(−1) = initial or 0.

    Each chunk is the unit lower block-bidiagonal system x(k) − m(k)·x(k−1) = c(k), solved
    by LAPACK's banded triangular solver (forward substitution, O(N·n²)); its first unknown
    is the state before the chunk, known, so its right-hand side there is that state.
    """
    count, n = c.shape
    x = np.empty((count, n))
    if count == 0:
        return x
    band = np.zeros((2 * n, (min(CHUNK, count) + 1) * n), order='F')
    blocks = _skewed_blocks(band, n)
    rhs = np.empty((len(blocks), n))
    previous = np.zeros(n) if initial is None else initial
    for start in range(0, count, CHUNK):
        stop = min(start + CHUNK, count)
        length = stop - start
        np.negative(m[start:stop], out=blocks[:length])
        blocks[length:] = 0.0
        rhs[0] = previous
        rhs[1:length + 1] = c[start:stop]
        rhs[length + 1:] = 0.0
        solved = _solve(band, rhs.reshape(-1, 1)).reshape(-1, n)
        x[start:stop] = solved[1:length + 1]
        previous = x[stop - 1]
    return x
