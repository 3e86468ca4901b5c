"""Compile the numeric kernels with numba when it is available.

The kernels are plain Python functions on floats, tuples and numpy arrays. With numba they
are compiled once and cached on disk; without it, or with ``NUMBA_DISABLE_JIT=1``, the very
same source runs as Python, slower but identical in meaning.

numba's cache is keyed on the source file of each compiled function only, so a kernel that
inlines an edited function from another module would be loaded stale. The cache therefore
lives in a folder named after a hash of every kernel module's source: any edit to any of
them starts a fresh cache.
"""

from __future__ import annotations

import hashlib
import os
import pathlib
from typing import Callable

try:
    import numba
except ImportError:  # pragma: no cover - exercised only where numba is absent
    numba = None

#: Modules whose functions are compiled (or inlined into compiled functions).
KERNEL_MODULES = ('_jit', 'plant', 'design_model', 'projection', 'controllers',
                  'simulation', 'batch', 'identification')


def _source_hash() -> str:
    digest = hashlib.sha256()
    here = pathlib.Path(__file__).resolve().parent
    for name in KERNEL_MODULES:
        path = here / f'{name}.py'
        if path.is_file():
            digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def cache_dir() -> pathlib.Path:
    """Return the folder of the compiled-kernel cache for this exact source."""
    base = os.environ.get('NUMBA_CACHE_DIR') or os.path.join(
        os.environ.get('XDG_CACHE_HOME') or os.path.expanduser('~/.cache'), 'hydraulic_arc')
    return pathlib.Path(base) / f'numba-{_source_hash()}'


if numba is not None:
    numba.config.CACHE_DIR = str(cache_dir())

#: True when the kernels are compiled (numba present and ``NUMBA_DISABLE_JIT`` not set).
JIT = numba is not None and not numba.config.DISABLE_JIT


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
