"""Compile the numeric kernels with numba when it is available.

The kernels are plain Python functions on floats, tuples and numpy arrays. With numba they
are compiled once (cached on disk); without it, or with ``NUMBA_DISABLE_JIT=1``, the very
same source runs as Python, slower but identical in meaning.
"""

from __future__ import annotations

from typing import Callable

try:
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None


def njit(function: Callable | None = None, **options) -> Callable:
    """Compile ``function`` in nopython mode with an on-disk cache, or return it as is."""
    def wrap(f: Callable) -> Callable:
        if numba is None:
            return f
        options.setdefault('cache', True)
        return numba.njit(**options)(f)
    return wrap(function) if function is not None else wrap


def prange(*args: int) -> range:
    """Return numba's parallel range inside compiled code, else the builtin range."""
    return range(*args)


if numba is not None:
    prange = numba.prange  # noqa: F811 - numba recognises its own prange only
