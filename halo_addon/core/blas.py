"""One BLAS thread while the core computes.

numpy's bundled OpenBLAS starts one thread per core for every matrix product. The core's
products are small ((8, 3) @ (3, B) in the tracer, pixel directions @ a 3-vector in the
renderers): a second thread saves little or no wall time and spins the rest. Measured on the
project machine (idle, 2 cores): the S2 render at (0.5°, 2^19) took 4.9 CPU-s for 3.3 s wall
with two BLAS threads and 3.3 CPU-s for the same wall time with one; two bake workers with two
threads each ran four threads on two cores (+1.4 s wall, +2.3 CPU-s of a 16 s bake).

:func:`limit_blas_threads` sets the count for good (the bake's worker processes);
:func:`one_blas_thread` sets it for a block and restores the caller's count afterwards (the
renderers, inside Blender or any other host process).
"""

from __future__ import annotations

from contextlib import contextmanager
import ctypes
import functools
import glob
import os
import re

import numpy as np

#: Names of OpenBLAS's thread setter in the builds numpy ships (64-bit-integer builds add a
#: suffix) and in a system OpenBLAS.
_SETTERS = ("openblas_set_num_threads64_", "scipy_openblas_set_num_threads64_",
            "openblas_set_num_threads", "scipy_openblas_set_num_threads")


def _openblas_libraries():
    """Paths of the OpenBLAS libraries loaded in this process (Linux), else numpy's bundled ones."""
    paths = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            paths = re.findall(r"(/\S*openblas\S*\.so[\w.]*)", fh.read())
    except OSError:
        pass
    if not paths:
        root = os.path.dirname(os.path.dirname(np.__file__))
        for pattern in ("numpy.libs/*openblas*", "numpy/.dylibs/*openblas*", "numpy/.libs/*openblas*"):
            paths += glob.glob(os.path.join(root, pattern))
    return list(dict.fromkeys(paths))


@functools.lru_cache(maxsize=None)
def _thread_functions():
    """``(setter, getter)`` pairs of every loaded OpenBLAS (getter None if absent)."""
    pairs = []
    for path in _openblas_libraries():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for name in _SETTERS:
            setter = getattr(lib, name, None)
            if setter is None:
                continue
            setter.argtypes = [ctypes.c_int]
            setter.restype = None
            getter = getattr(lib, name.replace("set_num_threads", "get_num_threads"), None)
            if getter is not None:
                getter.argtypes = []
                getter.restype = ctypes.c_int
            pairs.append((setter, getter))
            break
    return tuple(pairs)


def limit_blas_threads(n_threads=1):
    """Set the thread count of every loaded OpenBLAS to ``n_threads``.

    Returns
    -------
    bool
        True if at least one library accepted the setting; False where numpy uses another
        BLAS or none was found (then nothing changes).
    """
    pairs = _thread_functions()
    for setter, _ in pairs:
        setter(int(n_threads))
    return bool(pairs)


@contextmanager
def one_blas_thread():
    """Run a block with one BLAS thread, then restore each library's previous count."""
    pairs = _thread_functions()
    before = [getter() if getter is not None else None for _, getter in pairs]
    for setter, _ in pairs:
        setter(1)
    try:
        yield
    finally:
        for (setter, _), n in zip(pairs, before):
            if n is not None and n > 0:
                setter(int(n))


def single_blas_thread(fn):
    """Decorator: run ``fn`` inside :func:`one_blas_thread`."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return fn(*args, **kwargs)

    return wrapper
