"""
Optional ahead-of-use compilation of the scalar filter kernels with numba.

``njit`` compiles a function written in plain scalar Python (floats, math, indexing of
float64 arrays) with numba when it is installed, caching the machine code beside the module
(``cache=True``) so a process pays the compilation once per installation, not per start
(numba falls back to a user-wide cache folder when the package's own is read-only, and
where there is none at all each process compiles for itself, a few seconds).
Without numba the same function runs as plain Python: the same numbers, slower.
``COMPILED`` says which of the two is in use.
"""

from collections.abc import Callable

try:
    import numba
except ImportError:   # the filters still run, as plain Python
    numba = None

COMPILED = numba is not None


def njit(function: Callable) -> Callable:
    """Return function compiled by numba (no Python objects, cached), or as it is."""
    if numba is None:
        return function
    try:
        return numba.njit(cache=True, fastmath=False, error_model='numpy')(function)
    except RuntimeError:   # no writable cache location: compile in every process instead
        return numba.njit(cache=False, fastmath=False, error_model='numpy')(function)
