"""OpenBLAS on one thread, for the whole process, while a block of code runs.

labrig's numerical work is many small dense calls (a 27 x 27 triangular solve, a 120 x 120
matrix-vector product, the small factorisations of identification and synthesis). OpenBLAS
threads even those, and on a machine where other processes are busy its spinning worker threads
make each call take milliseconds instead of microseconds: an H-infinity norm at 27 states took
0.05-1.5 s instead of 2 ms. Inside :func:`one_blas_thread` every OpenBLAS copy of the process
runs on one thread; the previous counts come back when the last user leaves.

The wheels of numpy, scipy and slycot each bundle their own OpenBLAS with its own thread pool
(``<package>.libs/libscipy_openblas*.so``, entry points ``scipy_openblas_set_num_threads`` with
the 64-bit-integer suffix ``64_`` in numpy's); all installed copies are managed, and a system
OpenBLAS linked into the process (``openblas_set_num_threads``) as well. With another BLAS
(MKL, Accelerate, reference BLAS) there is nothing to manage and the context does nothing.

The setting is process-wide while active (pthread builds of OpenBLAS have no per-thread count):
other Python threads of the process also run their BLAS calls on one thread meanwhile. The
context is re-entrant and safe to enter from several Python threads at once: the first to enter
sets one thread, the last to leave restores the counts found on first entry.

Example::

    >>> import numpy as np
    >>> from labrig.blas import blas_thread_counts, one_blas_thread
    >>> with one_blas_thread():
    ...     x = np.linalg.solve(np.eye(3), np.ones(3))
    ...     all(count == 1 for count in blas_thread_counts().values())
    True
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

__all__ = ["blas_thread_counts", "one_blas_thread"]

#: Packages whose wheels bundle an OpenBLAS of their own (in ``<site-packages>/<name>.libs``).
_BUNDLING_PACKAGES = ("numpy", "scipy", "slycot")
#: (prefix, suffix) of the thread-count entry points: scipy-openblas 64-bit and 32-bit integer
#: builds, then the plain names of a system OpenBLAS.
_SYMBOLS = (("scipy_", "64_"), ("scipy_", ""), ("", ""))


@dataclass(frozen=True)
class _Pool:
    """One OpenBLAS copy: its name (the library file, or ``"process"``) and its entry points."""

    name: str
    get: Callable[[], int]
    put: Callable[[int], None]


def _bundled_libraries() -> list[Path]:
    """The OpenBLAS libraries of the installed wheels of :data:`_BUNDLING_PACKAGES` (located
    without importing the packages)."""
    found = []
    for package in _BUNDLING_PACKAGES:
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            continue
        folder = Path(next(iter(spec.submodule_search_locations))).resolve().parent
        found.extend(sorted((folder / f"{package}.libs").glob("*openblas*.so*")))
    return found


@functools.cache
def _pools() -> tuple[_Pool, ...]:
    """Every OpenBLAS copy reachable in this process (each once), or none."""
    pools = []
    seen = set()
    for lib in [*_bundled_libraries(), None]:
        try:
            dll = ctypes.CDLL(str(lib) if lib is not None else None)
        except OSError:
            continue
        for prefix, suffix in _SYMBOLS:
            get = getattr(dll, f"{prefix}openblas_get_num_threads{suffix}", None)
            put = getattr(dll, f"{prefix}openblas_set_num_threads{suffix}", None)
            if get is None or put is None:
                continue
            address = ctypes.cast(get, ctypes.c_void_p).value
            if address not in seen:
                seen.add(address)
                get.restype, get.argtypes = ctypes.c_int, []
                put.restype, put.argtypes = None, [ctypes.c_int]
                pools.append(_Pool(lib.name if lib is not None else "process", get, put))
            break
    return tuple(pools)


def blas_thread_counts() -> dict[str, int]:
    """The current thread count of each OpenBLAS copy, by library file name (``"process"`` for
    a system OpenBLAS linked into the interpreter); empty when no OpenBLAS is found.

    Example::

        >>> counts = blas_thread_counts()     # e.g. {'libscipy_openblas64_-32a4b2a6.so': 2, ...}
        >>> all(isinstance(n, int) and n >= 1 for n in counts.values())
        True
    """
    return {pool.name: int(pool.get()) for pool in _pools()}


_lock = threading.Lock()
_depth = 0
_saved: list[tuple[_Pool, int]] = []


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Every OpenBLAS copy of the process on one thread inside; the previous counts restored when
    the last (nested or concurrent) user leaves, also after an exception.

    Example::

        >>> import numpy as np
        >>> with one_blas_thread():
        ...     q, r = np.linalg.qr(np.ones((200, 20)))
        >>> q.shape
        (200, 20)
    """
    global _depth
    with _lock:
        if _depth == 0:
            _saved[:] = [(pool, int(pool.get())) for pool in _pools()]
            for pool, count in _saved:
                if count != 1:
                    pool.put(1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                for pool, count in _saved:
                    if count != 1:
                        pool.put(count)
                _saved.clear()
