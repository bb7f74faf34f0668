"""One BLAS thread for the identification tests.

The tall, skinny products and factorisations of subspace identification and PEM gain little from
BLAS threads, and on a busy machine with pytest-xdist (two workers on two cores, each with its own
OpenBLAS pool) threaded OpenBLAS calls run many times slower. The fixture pins the OpenBLAS of the
numpy and scipy wheels (each bundles its own) to one thread for a test module, then restores it.
"""

from __future__ import annotations

import ctypes
from collections.abc import Iterator
from pathlib import Path

import numpy
import pytest
import scipy


def _pools() -> list[tuple[ctypes.CDLL, str]]:
    found = []
    for package, suffix in ((numpy, "64_"), (scipy, "")):
        libdir = Path(package.__file__).resolve().parent.parent / f"{package.__name__}.libs"
        for path in sorted(libdir.glob("libscipy_openblas*.so")):
            lib = ctypes.CDLL(str(path))
            name = f"scipy_openblas_set_num_threads{suffix}"
            if hasattr(lib, name) and hasattr(lib, f"scipy_openblas_get_num_threads{suffix}"):
                found.append((lib, suffix))
    return found


_POOLS = _pools()


@pytest.fixture(autouse=True, scope="module")
def one_blas_thread() -> Iterator[None]:
    old = [getattr(lib, f"scipy_openblas_get_num_threads{s}")() for lib, s in _POOLS]
    for lib, s in _POOLS:
        getattr(lib, f"scipy_openblas_set_num_threads{s}")(1)
    try:
        yield
    finally:
        for (lib, s), n in zip(_POOLS, old, strict=True):
            getattr(lib, f"scipy_openblas_set_num_threads{s}")(n)
